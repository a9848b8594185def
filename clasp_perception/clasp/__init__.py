"""The CLASP stage (paper §4): a particle filter over latent shapes, updated at each robot
measurement by projecting particles onto the free-space and contact constraints, with the paper's
baselines and ablations beside it."""
