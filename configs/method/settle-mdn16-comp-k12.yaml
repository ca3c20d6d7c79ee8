# Multi-start learned Settling, short: 16 draws of the set-encoder MDN, 12 steps each on the
# compositional critic, the lowest critic energy kept. Chosen after the compute sweep at K = 6 (the
# first 200 evaluation contexts), where 12 steps from 8 starts were as valid as 100: a short
# relaxation fixes a sample's collisions before the path drifts to the critic's own, less precise,
# minima. K = 8 and 10 played no part in the choice.
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (16 MDN-set starts x 12 steps + comp. critic)
proposal: mdn_set
constraint: comp_critic
trials: 10             # the critic's: 10 configs on validation seeds (t0-t4, then c1, c2, c4-c6; docs/slalom.md)
starts: 16
operator:
  lr: 0.002
  steps: 12
  sigma: 0.0
