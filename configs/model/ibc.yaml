# Implicit BC: an energy trained with InfoNCE (settling.models.ibc.IBCEnergy).
_target_: settling.models.ibc.IBCEnergy
hidden: 128            # width of each hidden layer
depth: 3               # number of hidden layers
activation: silu       # silu, softplus, tanh or gelu
box_pad: 0.1           # the sampling box: the demonstrations' range widened by this share
encoder: flat          # 'flat': the feature vector; 'set': a set encoder over the obstacles (any number)
encoder_width: 64      # width of the set encoder's token network
negatives: 32             # per positive: uniform in the training box ...
langevin_fraction: 0.5    # ... this share refined by Langevin on the current energy ...
langevin_steps: 3
langevin_step_size: 0.01
langevin_noise: 0.1
near_fraction: 0.0        # ... and this share the positive + N(0, near_sigma^2) (standardised)
near_sigma: 0.1
langevin: linear          # the Langevin of training and inference: linear (this project's) or ibc (the released recipe)
grad_margin: null         # IBC's gradient penalty at the counter-examples (null: off)
