"""nocsforge_core.seeds gives the numbers the earlier per-site formulas gave (expected values
captured from the code before the seeds moved here), so the same seed still gives the same bytes."""
from __future__ import annotations

import numpy as np

from nocsforge_core.seeds import digest, hash_int, make_rng, seed_sequence, stable_seed, torch_seed, torch_seed32


def test_frame_streams_match_the_frame_generator_of_before():
    # datagen.sample.frame_rng(seed, split, index, attempt, stream); train is split code 0, val 1
    assert make_rng(0, 0, 0, 0, "scene").integers(0, 2**62, 2).tolist() == [2731049535896323675, 324570426209814642]
    assert make_rng(7, 1, 12, 2, "harmonize").integers(0, 2**62, 2).tolist() == [4372833384778280237,
                                                                                  2427989371612098030]
    assert make_rng(123456, 0, 99, 1, "depth_sensor").integers(0, 2**62, 1).tolist() == [1135692970607769136]


def test_procedural_assets_match_their_digests_of_before():
    mug = make_rng(hash_int("nocsforge/procedural_meshes/v1/mug/train", 16), 0)
    assert mug.integers(0, 2**62, 2).tolist() == [1538834146015415678, 1525020896165026779]
    bg = seed_sequence(hash_int("nocsforge/procedural-background/v1/train", 16), 0).spawn(3)
    assert bg[0].generate_state(4).tolist() == [1687858120, 1438607352, 2412129121, 3913927686]
    assert bg[1].generate_state(4).tolist() == [1754482635, 4139343484, 3490236785, 3970719304]


def test_hashes_of_names_and_contents():
    assert hash_int("bg0") == 6139602390775119032  # the support-plane RANSAC seed of a background
    assert hash_int("real/scene_1/0001") == 17127925848598020925
    assert hash_int(np.arange(9.0, dtype=np.float32).tobytes()) == 17736479658221264619  # points_seed
    assert hash_int(b"") == hash_int("") == 1449310910991872227
    assert digest("3/model_x").hex() == "31c6df165765e10f1e6396e6f98299634a4018dd6cb0d2d09cd9e4f68017052d"


def test_stable_seed_of_mixed_parts():
    assert stable_seed("depth_augment", "train/0001") == 14205790626107096349
    assert stable_seed("cached_pixels", "f", 3) == 8844867420554790157
    assert stable_seed("model_points", "abc", 1024) == 16343464368501888838
    assert stable_seed("gap", 0, "x", 2) == 13413961114373732060
    assert stable_seed() == 11823289474629449774


def test_torch_seeds_of_the_training_streams_and_sampler():
    assert torch_seed(0, 0, 0) == 7896617691693857887
    assert torch_seed(5, 3, 1) == 235725461354084615
    assert torch_seed(2**31, 100, 0, 1) == 5747490836779874927
    assert torch_seed32(0, 0) == 2968811710 and torch_seed32(3, 7) == 2580024465
    assert torch_seed32(2**40, 1) == 3531943370
    assert all(0 <= torch_seed(s, 1) < 2**63 for s in range(20))


def test_make_rng_is_default_rng_of_the_parts():
    for parts in [(0,), (5, 17), (2**40, 3, 1, 9), (np.int64(7), np.int64(2))]:
        a = np.random.default_rng(list(parts)).integers(0, 2**62, 4)
        assert np.array_equal(a, make_rng(*parts).integers(0, 2**62, 4))
    assert np.array_equal(np.random.default_rng(0x5EED_D075).random(3), make_rng(0x5EED_D075).random(3))
