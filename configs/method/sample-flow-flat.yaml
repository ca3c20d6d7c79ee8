# One draw of the flow-matching policy: Euler integration of its velocity field in 10 steps.
_target_: settling.methods.samplers.Sample
label: flow matching
model: flow
steps: 10              # Euler steps (one network evaluation each)
