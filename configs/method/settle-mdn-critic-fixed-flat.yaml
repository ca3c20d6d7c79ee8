# Learned Settling from the MDN's best component.
_target_: settling.methods.settling.Settling
label: learned Settling (MDN init + critic)
proposal: mdn
constraint: critic
operator:
  lr: 0.03
