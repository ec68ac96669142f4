# The authors' configuration, for a GPU (groot_train uses CUDA when present).
model: paper
epochs: 100
batch_size: 16
lr: 0.0001
weight_decay: 0.0001
grad_clip: 100.0
restart_epochs: 25
seed: 0
