# Multi-start learned Settling: 8 draws of the set-encoder MDN, each settled on the compositional
# critic, the lowest critic energy kept (no validity oracle). The draws already break ties: sigma 0.
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (8 MDN-set starts + comp. critic)
proposal: mdn_set
constraint: comp_critic
starts: 8
operator:                # lr: the trained critic's local Lipschitz constant L is ~450-600 at the sampler's starts (K = 6), the descent lemma needs lr < 2/L; the report checks lr L
  lr: 0.002
  steps: 100
  sigma: 0.0
