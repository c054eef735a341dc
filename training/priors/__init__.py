"""Category shape priors (NOCS-frame point sets, one per category) from the training split's
object models: :mod:`~training.priors.build` (the kinds, the cache), :mod:`~training.priors.autoencoder`
(SPD's point autoencoder for ``mean_embedding``), :mod:`~training.priors.command` (``nocsforge prior``)."""
from training.priors.build import PRIOR_KINDS, AutoencoderConfig, PriorConfig, build_priors, load_priors, save_priors

__all__ = ["PRIOR_KINDS", "AutoencoderConfig", "PriorConfig", "build_priors", "load_priors", "save_priors"]
