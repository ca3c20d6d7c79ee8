# A conditional flow-matching policy (rectified flow, few-step Euler sampling; settling.models.flow.FlowMatching).
_target_: settling.models.flow.FlowMatching
hidden: 128
depth: 3
activation: silu
encoder: flat          # 'set': a set encoder over the obstacles (any number)
encoder_width: 64
sample_steps: 10       # Euler steps when a method does not say
