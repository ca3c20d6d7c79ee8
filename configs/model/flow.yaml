# A conditional flow-matching policy (rectified flow, few-step Euler sampling; settling.models.flow.FlowMatching).
_target_: settling.models.flow.FlowMatching
hidden: 128            # width of each hidden layer
depth: 3               # number of hidden layers
activation: silu       # silu, softplus, tanh or gelu
encoder: flat          # 'set': a set encoder over the obstacles (any number)
encoder_width: 64      # width of the set encoder's token network
sample_steps: 10       # Euler steps when a method does not say
