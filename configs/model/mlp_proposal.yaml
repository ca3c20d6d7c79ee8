# The mean-seeking proposal pi(c), an MLP trained with squared loss (settling.models.proposal.MLPProposal).
_target_: settling.models.proposal.MLPProposal
hidden: 64
depth: 2
activation: silu
encoder: flat          # 'flat': the feature vector; 'set': a set encoder over the obstacles (any number)
encoder_width: 64
