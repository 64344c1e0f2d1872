"""The network of the paper's Figure 2 (network, modules), its config, losses, kinematics in torch, skeleton batches, checkpoints and the T-pose the model sees."""
