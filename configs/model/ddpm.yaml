# A conditional DDPM over the state's free coordinates (settling.models.ddpm.DDPM).
_target_: settling.models.ddpm.DDPM
diffusion_steps: 50    # the chain's length; sampling may respace it to fewer (the method's steps)
hidden: 128            # width of each hidden layer
depth: 3               # number of hidden layers
activation: silu       # silu, softplus, tanh or gelu
encoder: flat          # 'flat': the feature vector; 'set': a set encoder over the obstacles (any number)
encoder_width: 64      # width of the set encoder's token network
