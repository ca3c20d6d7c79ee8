# A mixture density network over the state's free coordinates (settling.models.mdn.MDN).
_target_: settling.models.mdn.MDN
components: 4          # mixture components
hidden: 64             # width of each hidden layer
depth: 2               # number of hidden layers
activation: silu       # silu, softplus, tanh or gelu
sigma_min: 0.01        # floor on every component std (standardised units)
encoder: flat          # 'flat': the feature vector; 'set': a set encoder over the obstacles (any number)
encoder_width: 64      # width of the set encoder's token network
