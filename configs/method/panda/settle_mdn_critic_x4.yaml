# Learned Settling, multi-start: 4 MDN draws settled on the compositional critic, the lowest critic energy kept
# (no checker).
_target_: settling.methods.settling.MultiStartSettling
label: learned Settling (4 MDN starts + critic)
proposal: mdn_set
constraint: prim_critic
trials: 11             # critic configs tried on the validation split (docs/panda.md)
starts: 4
