# The Panda's compositional critic (settling.tasks.panda.critic.PrimitiveCritic): one learned potential of a
# (sphere, primitive) clearance, summed over the arm's spheres at every waypoint and over the scene's primitives.
_target_: settling.tasks.panda.critic.PrimitiveCritic
hidden: 32             # width of the pair potential's hidden layers
depth: 2               # number of hidden layers
activation: silu       # silu, softplus, tanh or gelu
reach: 0.08            # a primitive acts on spheres within this clearance (m)
scale: 0.03            # the clearance's unit in the potential's input (m)
quality_hidden: 32     # width of the path-quality and joint-range networks
margin: 1.0
energy_reg: 0.0001       # pins the energy's offset; 0.01 capped the obstacle term (validation: docs/panda.md)
grad_reg: 0.0
dsm_weight: 0.0
dsm_sigmas: [0.05]
substeps: 4            # configurations per segment the obstacle sum reads (1: the waypoints alone)
ends: 0                # configurations in the first and last segment (0: substeps, as the others)
limits: 1000.0         # weight of the known squared excess beyond the URDF's joint limits (0: off)
pair: monotone         # the pair potential: free (an MLP of the clearance) or monotone (decreasing in it)
heads: 4               # softplus ramps of the monotone pair potential
goal_input: true       # the pair potential also reads the goal's own clearance of the pair (a grasp's way in)
