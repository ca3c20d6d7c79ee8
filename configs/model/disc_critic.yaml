# The planar arm's compositional critic (settling.tasks.arm.critic.DiscCritic): one monotone potential of a
# (link, disc) clearance, summed over the links at every configuration and over the discs, plus a path quality.
_target_: settling.tasks.arm.critic.DiscCritic
hidden: 32             # width of the pair potential's hidden layers
depth: 2
activation: silu
reach: 0.1             # a disc acts on links within this clearance
scale: 0.03            # the clearance's unit in the potential's input
quality_hidden: 32
heads: 4               # softplus ramps of the monotone pair potential
substeps: 4            # configurations per segment the disc sum reads
limits: 1000.0         # weight of the known squared excess beyond the joint limits
margin: 1.0
energy_reg: 0.001
grad_reg: 0.0
dsm_weight: 0.0
dsm_sigmas: [0.05]
