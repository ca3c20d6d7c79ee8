# The one training loop's settings (settling.learning.loop.TrainerConfig); every key has a default there.
steps: 1500
batch_size: 256
lr: 1.0e-3
