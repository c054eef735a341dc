"""The domain-gap report between two datasets (``nocsforge gap A B``, :mod:`studies.gap.command`).

Datasets are given as ``PATH``, ``PATH:LAYOUT`` or ``PATH:LAYOUT:SPLIT`` (LAYOUT one of auto,
nocsforge, camera25, real275, bop; empty fields take the defaults, so ``PATH::test`` works). Default
layout auto; default split ``val``, or ``test`` for REAL275 (which has no val split). At most
``--max-frames`` frames per set are measured, drawn without replacement by
``np.random.default_rng(seed)`` (one fresh generator per set, so a set's sample does not
depend on what it is compared with).

Sections, each with a plot, the numbers (``gap.json``) and one sentence saying which way the
gap points:

- Depth noise vs distance (after Nguyen, Izadi & Lovell, 3DIMPVT 2012, who measured Kinect
  noise on planes, the way sensor models are validated). The depth is cut
  into non-overlapping ``window`` x ``window`` windows; a window with at least
  ``plane_min_valid`` of its pixels valid and no depth edge or mask border inside is
  back-projected (OpenCV camera frame, metres) and fitted by least squares with the plane
  ``z = a x + b y + c`` (residuals along the optical axis, the axis of depth noise); its
  residual std uses ``n - 3`` degrees of freedom. Plotted: the median residual std (mm) per
  distance bin (the window's mean depth); the median keeps windows on curved surfaces from
  mattering.
- Holes (depth 0): the rate overall, within ``edge_band_px`` pixels (Chebyshev) of a depth
  edge or an instance-mask border, away from them, and per distance bin over
  ``hole_window``-pixel windows, each at the median depth of its valid pixels (windows without
  any valid pixel have no distance: they are counted apart). A depth edge is a jump between
  4-neighbours that both have depth of more than ``depth_edge_rel`` times the nearer depth;
  a hole's border is not an edge.
- Per-instance distributions (instances with mask pixels, as the field's loaders keep them),
  per category and overall: distance ``||t||`` (m); viewing elevation ``90 deg - angle(-ray,
  up)`` with ``ray = t / ||t||`` and ``up = R[:, 1]`` (NOCS +y; 90 deg = seen from straight
  above); in-plane rotation of the projected up axis in the image (deg, 0 = up points up the
  image, positive clockwise as displayed); metric size: diagonal ``s`` and extents
  ``s * nocs_extents`` (m); visible fraction = mask pixels / area of the convex hull of the
  projected 3D box (a rendered full silhouette is not in the files: this is exact for box
  shapes and below 1 for rounder ones even when unoccluded; truncation by the image border
  counts as not visible).
- Image statistics per frame: brightness (mean grey level), colour (mean R, G, B and their
  chromaticity, mean HSV saturation), sharpness (variance of the Laplacian, Pech-Pacheco et al.,
  ICPR 2000) and noise (Immerkaer's estimator, :func:`nocsforge_core.images.image_noise_sigma`).
- Learned-feature distance (``--checkpoint``): the Frechet distance (Dowson & Landau 1982; as
  FID, Heusel et al., NeurIPS 2017) between Gaussians fitted to the trained encoder's
  per-instance features (``model.encode``). Features are first projected on the top
  ``fd_max_dims`` principal axes of the two sets pooled, so that sets of a few dozen instances
  give a well-posed covariance; as the projection is 1-Lipschitz this is a lower bound of the
  full-dimensional distance. As finite samples bias the distance upwards (about dims / n), the
  noise floor is taken at equal sizes: half of A to the other half vs half of A to as many of B.

Distributions are compared by the Wasserstein-1 distance (``scipy.stats.wasserstein_distance``,
in the quantity's unit) and their means. Outputs in ``--out``: ``report.md``, ``report.html``
(self-contained, plots embedded as base64 PNG), ``gap.json`` (every number), the PNG plots.
Same inputs and seed give the same bytes.

Modules: :mod:`~studies.gap.measure` (datasets, one set's measurements), :mod:`~studies.gap.depth`,
:mod:`~studies.gap.instances` and :mod:`~studies.gap.images` (the measures),
:mod:`~studies.gap.features` (Frechet distance), :mod:`~studies.gap.compare` (numbers and
sentences), :mod:`~studies.gap.plots` and :mod:`~studies.gap.report` (the files, written
with :mod:`nocsforge_core.report`), :mod:`~studies.gap.command` (the command).
"""
from studies.gap.command import add_arguments, gap_report, main, run
from studies.gap.compare import compare_sets, compare_values, describe, gap_sentence
from studies.gap.depth import binned, depth_edges, hole_windows, plane_fit_residuals
from studies.gap.features import compare_features, encode_samples, frechet_distance, gaussian_frechet
from studies.gap.images import IMAGE_KEYS, image_statistics
from studies.gap.instances import INSTANCE_KEYS, box_visible_fraction, elevation_deg, inplane_deg
from studies.gap.measure import (DatasetSpec, GapConfig, SetMeasures, measure_frame, measure_set, open_spec,
                                  parse_dataset_spec, sample_frames)
from studies.gap.report import write_report

__all__ = ["add_arguments", "gap_report", "main", "run", "compare_sets", "compare_values", "describe", "gap_sentence",
           "binned", "depth_edges", "hole_windows", "plane_fit_residuals", "compare_features", "encode_samples",
           "frechet_distance", "gaussian_frechet", "IMAGE_KEYS", "image_statistics", "INSTANCE_KEYS",
           "box_visible_fraction", "elevation_deg", "inplane_deg", "DatasetSpec", "GapConfig", "SetMeasures",
           "measure_frame", "measure_set", "open_spec", "parse_dataset_spec", "sample_frames", "write_report"]
