# A mixture density network over the state's free coordinates (settling.models.mdn.MDN).
_target_: settling.models.mdn.MDN
components: 4
hidden: 64
depth: 2
activation: silu
sigma_min: 0.01        # floor on every component std (standardised units)
encoder: flat
encoder_width: 64
