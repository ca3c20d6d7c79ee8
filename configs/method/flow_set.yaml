# One draw of the set-encoder flow-matching policy: Euler integration of its velocity field in 10 steps.
_target_: settling.methods.samplers.Sample
label: flow matching (set)
model: flow_set
trials: 4              # 16k training steps won (8k, 512 wide, 50 Euler steps)
steps: 10              # Euler steps (one network evaluation each)
