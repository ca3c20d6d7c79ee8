# One draw of the set-encoder flow-matching policy: Euler integration of its velocity field in 10 steps.
_target_: settling.methods.samplers.Sample
label: flow matching (set)
model: flow_set
trials: 5              # 8k, 16k and 32k training steps, 512 wide, 50 Euler steps: 32k won (docs/slalom.md)
steps: 10              # Euler steps (one network evaluation each)
