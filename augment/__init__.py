"""Shape, pose, point, colour, mask and depth-sensor augmentation with exact label updates.

Usable at generation time (meshes, depth images) and on the fly in training (one numpy
sample, or a torch batch ``points (B, N, 3)`` on CPU or CUDA). See :mod:`augment.pipeline`.
Imports are lazy so that ``import augment.depth`` does not pull in torch.
"""
from __future__ import annotations

from nocsforge_core.lazy import lazy_exports

_EXPORTS = {
    "build_pipeline": "augment.pipeline", "Pipeline": "augment.pipeline", "DEFAULT_PIPELINE": "augment.pipeline",
    "default_pipeline": "augment.pipeline", "AugmentBlock": "augment.pipeline", "AugmentConfigError": "augment.pipeline",
    "deform_mesh_vertices": "augment.pipeline", "label_consistency_error": "augment.diagnostics",
    "contact_sheet": "augment.diagnostics", "size_distributions": "augment.diagnostics", "perturb_mask": "augment.masks",
    "jitter_box": "augment.masks", "resample": "augment.points", "apply_depth_model": "augment.depth",
    "DEPTH_MODELS": "augment.depth",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
