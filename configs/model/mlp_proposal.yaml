# The mean-seeking proposal pi(c), an MLP trained with squared loss (settling.models.proposal.MLPProposal).
_target_: settling.models.proposal.MLPProposal
hidden: 64             # width of each hidden layer
depth: 2               # number of hidden layers
activation: silu       # silu, softplus, tanh or gelu
encoder: flat          # 'flat': the feature vector; 'set': a set encoder over the obstacles (any number)
encoder_width: 64      # width of the set encoder's token network
