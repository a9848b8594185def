"""Shape priors: the plugin interface (:mod:`clasp_perception.priors.interface`), training data
made from the shape library, and training. Priors themselves are plugins (entry-point group
``clasp_perception.shape_priors``); the first-party ones live in ``plugins/``."""
