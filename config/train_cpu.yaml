# groot_train defaults for a 2-core CPU (docs/training.md): the `cpu-ee` model (narrower PointNet, group centres
# also relative to the end effector, which the policy acts on) and lr 3e-4 (the authors use 1e-4; 3e-4 converges
# within a CPU budget), otherwise the authors' recipe.
model: cpu-ee
epochs: 100
batch_size: 16
lr: 0.0003
weight_decay: 0.0001
grad_clip: 100.0
restart_epochs: 25
seed: 0
# Grasp-size augmentation (groot_policy.train.scale_gripper_closure): each window's finger opening read as if
# the fingers had closed on an object up to ~2.8x wider across them. Without it a lift policy trained on the
# 4 cm cube did not lift a 6 cm box it had closed on (the fingers stop 6.3 cm apart, an opening the demos show
# only while open); with it the lift policy lifts wider new objects too (docs/training.md).
gripper_closure_scale: [0.35, 1.0]
