# Multi-start learned Settling: 4 draws of the set-encoder MDN, each settled on the compositional
# critic, the lowest critic energy kept (no validity oracle). The draws already break ties: sigma 0.
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (4 MDN-set starts + comp. critic)
proposal: mdn_set
constraint: comp_critic
starts: 4
operator:
  lr: 0.002
  steps: 100
  sigma: 0.0
