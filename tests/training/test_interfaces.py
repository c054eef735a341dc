"""What every estimator plugs into: the data block's extra inputs (RGB crops, intrinsics,
category priors), the prior kinds, optimisers and LR schedules, the config-versus-model
check, recipes, ``nocsforge models``, ``set_epoch`` and bit-exact resume with Ranger."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from nocsforge_testing import REPO, TINY_MODEL
from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset
from training.config import ConfigError, load_config, parse_config, select_recipe
from training.datasets import collate
from training.loop import build_datasets, train
from training.models import MODELS, BaselineModel
from training.models.listing import describe
from training.optim import Lookahead, lr_factor, make_optimizer
from training.priors.autoencoder import chamfer, reconstruction_error, train_autoencoder
from training.priors.build import PriorConfig, build_priors, cached_priors, collect_models, load_priors, medoid_index


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data")
    frames = [render_frame(demo_objects(v)) for v in range(6)]
    return write_nocsforge_dataset(root, {"train": frames[:5], "val": frames[5:]})


def config(dataset: Path, out: Path, **blocks) -> dict:
    cfg = {"seed": 0, "device": "cpu", "threads": 1, "out_dir": str(out),
           "data": {"train": [{"layout": "nocsforge", "root": str(dataset), "split": "train"}],
                    "n_points": 64, "n_model_points": 0, "batch_size": 4},
           "model": {"name": "baseline", "params": dict(TINY_MODEL)},
           "schedule": {"epochs": 2}, "log": {"every_steps": 1, "progress": False, "tensorboard": False}}
    for k, v in blocks.items():
        cfg[k] = {**cfg[k], **v} if isinstance(cfg.get(k), dict) and isinstance(v, dict) else v
    return cfg


# -- the data block --------------------------------------------------------------------------
def test_data_block_gives_the_documented_batch_keys(tmp_path, dataset):
    cfg = parse_config(config(dataset, tmp_path / "run", data={
        "train": [{"layout": "nocsforge", "root": str(dataset), "split": "train"}], "n_points": 64,
        "n_model_points": 32, "batch_size": 4, "with_rgb": True, "crop_size": 32, "with_intrinsics": True,
        "prior": {"kind": "medoid", "points": 48}, "cache_dir": str(tmp_path / "cache")}))
    train_set, _, _ = build_datasets(cfg, with_val=False)
    batch = collate([train_set[i] for i in range(6)])
    B = 6
    assert batch["points"].shape == (B, 64, 3) and batch["model_points"].shape == (B, 32, 3)
    assert batch["rgb"].shape == (B, 3, 32, 32) and batch["rgb"].dtype == torch.float32
    assert 0 <= float(batch["rgb"].min()) and float(batch["rgb"].max()) <= 1
    assert batch["mask"].shape == (B, 32, 32) and batch["crop_box"].shape == (B, 4)
    assert batch["choose"].shape == (B, 64) and batch["choose"].dtype == torch.int64
    assert int(batch["choose"].min()) >= 0 and int(batch["choose"].max()) < 32 * 32
    # choose indexes the crop: each point's pixel lies (nearest resampling aside) in the instance mask.
    inside = torch.gather(batch["mask"].flatten(1), 1, batch["choose"])
    assert float(inside.float().mean()) > 0.9
    index = train_set.datasets[0].index
    assert batch["K"].shape == (B, 3, 3) and batch["K"].dtype == torch.float32
    np.testing.assert_allclose(batch["K"].numpy(), np.broadcast_to(index.K, (B, 3, 3)), rtol=1e-6)
    assert batch["prior"].shape == (B, 48, 3) and batch["prior"].dtype == torch.float32
    assert float(batch["prior"].abs().max()) <= 0.5
    for b in range(B):  # one prior per category: the category's (only) training model here
        model_id = {1: "bottle_a", 3: "camera_a", 6: "mug_a"}[int(batch["cls_id"][b])]
        np.testing.assert_array_equal(batch["prior"][b].numpy(), index.model_points(model_id, 48))


def test_config_is_checked_against_the_model(tmp_path, dataset, monkeypatch):
    class NeedsAll(BaselineModel):
        needs_rgb = needs_prior = needs_intrinsics = needs_model_points = True

    monkeypatch.setitem(MODELS, "needs_all", NeedsAll)
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(config(dataset, tmp_path, model={"name": "needs_all", "params": {}})))
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert str(path) in msg and "model.name: needs_all needs" in msg
    for key in ("data.with_rgb: true", "data.with_intrinsics: true", "data.prior", "data.n_model_points > 0"):
        assert key in msg
    ok = config(dataset, tmp_path, model={"name": "needs_all", "params": {}},
                data={"with_rgb": True, "with_intrinsics": True, "prior": {"kind": "random"}, "n_model_points": 16})
    assert parse_config(ok).data.prior.kind == "random"


@pytest.mark.parametrize("schedule, key", [
    ({"kind": "step"}, "schedule.milestones"),
    ({"kind": "step", "milestones": [5, 3], "factors": [0.5, 0.1]}, "schedule.milestones"),
    ({"kind": "cosine", "milestones": [5], "factors": [0.5]}, "only for kind 'step'"),
    ({"kind": "linear"}, "schedule.kind"),
])
def test_schedule_and_optimiser_values_are_validated(tmp_path, dataset, schedule, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.").replace("'", "'")):
        parse_config(config(dataset, tmp_path, schedule=schedule), "x.yaml")
    with pytest.raises(ConfigError, match="optim.kind"):
        parse_config(config(dataset, tmp_path, optim={"kind": "sgd"}), "x.yaml")


# -- priors ----------------------------------------------------------------------------------
def _cloud(rng, centre, n=64):
    return (np.asarray(centre, np.float32) + 0.02 * rng.normal(size=(n, 3))).astype(np.float32)


def test_prior_kinds_medoid_random_and_missing_categories():
    rng = np.random.default_rng(0)
    # Three bottles along x: the middle one is closest to the others (the medoid).
    bottles = [("a", _cloud(rng, [-0.3, 0, 0])), ("b", _cloud(rng, [0.02, 0, 0])), ("c", _cloud(rng, [0.3, 0, 0]))]
    models = {1: bottles, 2: [("bowl", _cloud(rng, [0, 0.1, 0]))], 3: [], 4: [], 5: [], 6: []}
    assert medoid_index(np.stack([p for _, p in bottles])) == 1
    t = build_priors(models, PriorConfig(kind="medoid", points=64))
    np.testing.assert_array_equal(t["priors"][0], bottles[1][1])
    assert str(t["chosen"][0]) == "b" and t["present"].tolist() == [True, True, False, False, False, False]
    assert t["n_models"].tolist() == [3, 1, 0, 0, 0, 0]
    assert np.all(np.abs(t["priors"]) <= 0.5)  # the stand-in spheres too
    draws = {str(build_priors(models, PriorConfig(kind="random", points=64, seed=s))["chosen"][0]) for s in range(12)}
    assert draws <= {"a", "b", "c"} and len(draws) > 1
    r1, r2 = (build_priors(models, PriorConfig(kind="random", points=64, seed=3)) for _ in range(2))
    np.testing.assert_array_equal(r1["priors"], r2["priors"])


@pytest.mark.slow
def test_mean_embedding_autoencoder_learns_and_the_prior_is_cached(tmp_path, dataset, monkeypatch):
    rng = np.random.default_rng(1)
    shapes = np.stack([_cloud(rng, [0.1 * k - 0.2, 0, 0], 64) for k in range(5)])
    net0, _ = train_autoencoder(shapes, code_dim=16, n_points=64, epochs=1, lr=1e-3, batch_size=5, seed=0, width=8)
    net, hist = train_autoencoder(shapes, code_dim=16, n_points=64, epochs=60, lr=3e-3, batch_size=5, seed=0,
                                  width=8)
    assert reconstruction_error(net, shapes) < 0.5 * reconstruction_error(net0, shapes)
    assert hist[-1] < hist[0]
    a = chamfer(torch.as_tensor(shapes[:2]), torch.as_tensor(shapes[:2]))
    assert float(a.abs().max()) < 1e-8  # a set is its own nearest neighbour

    cfg = parse_config(config(dataset, tmp_path, data={"n_model_points": 0, "cache_dir": str(tmp_path / "cache")}))
    train_set, _, _ = build_datasets(cfg, with_val=False)
    pc = PriorConfig(kind="mean_embedding", points=64, autoencoder={"epochs": 20, "width": 8, "code_dim": 16})
    t1 = cached_priors(train_set, pc, tmp_path / "cache")
    files = list((tmp_path / "cache" / "priors").glob("*.npz"))
    assert len(files) == 1 and str(t1["key"]) in files[0].name
    assert t1["priors"].shape == (6, 64, 3) and np.all(np.abs(t1["priors"]) <= 0.5)
    assert len(t1["ae_loss"]) == 20 and t1["ae_loss"][-1] < t1["ae_loss"][0]
    import training.priors.build as build

    monkeypatch.setattr(build, "train_autoencoder", lambda *a, **k: pytest.fail("the cache was not used"))
    t2 = cached_priors(train_set, pc, tmp_path / "cache")
    np.testing.assert_array_equal(t1["priors"], t2["priors"])
    other = cached_priors(train_set, pc.model_copy(update={"kind": "medoid"}), tmp_path / "cache")
    assert len(list((tmp_path / "cache" / "priors").glob("*.npz"))) == 2
    models = collect_models(train_set, 64)
    np.testing.assert_array_equal(other["priors"][0], models[1][0][1])


def test_prior_command_writes_an_npz(tmp_path, dataset, capsys):
    from nocsforge.cli import main

    out = tmp_path / "prior.npz"
    assert main(["prior", "--data", str(dataset), "--out", str(out), "--kind", "medoid", "--points", "32"]) == 0
    t = load_priors(out)
    assert t["priors"].shape == (6, 32, 3) and str(t["kind"]) == "medoid"
    assert "bottle" in capsys.readouterr().out
    assert main(["prior", "--data", str(dataset), "--out", str(out), "--points", "4"]) == 2
    assert "--points" in capsys.readouterr().err
    assert main(["prior", "--data", str(tmp_path / "nowhere"), "--out", str(out)]) == 2


# -- optimisers and schedules ------------------------------------------------------------------
class _S:  # a schedule block
    def __init__(self, **kw):
        self.__dict__.update({"warmup_steps": 0, "min_lr_ratio": 0.0, "milestones": [], "milestone_steps": [], "factors": [],
                              "anneal_start": 0.72, **kw})


def test_flat_anneal_and_step_factors_hand_computed():
    s = _S(kind="flat_anneal", warmup_steps=10, anneal_start=0.5, min_lr_ratio=0.1)
    total = 100
    assert lr_factor(s, 0, total, 10) == pytest.approx(0.1)  # warm-up (step + 1) / 10
    assert lr_factor(s, 4, total, 10) == pytest.approx(0.5)
    assert lr_factor(s, 10, total, 10) == 1.0 and lr_factor(s, 49, total, 10) == 1.0  # flat
    assert lr_factor(s, 50, total, 10) == pytest.approx(1.0)  # cosine starts at 50
    assert lr_factor(s, 75, total, 10) == pytest.approx(0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 0.5)))
    assert lr_factor(s, 100, total, 10) == pytest.approx(0.1)
    st = _S(kind="step", milestones=[5, 10], factors=[0.6, 0.3])
    # 8 steps per epoch: epochs 0-4 (steps 0-39) x1, epochs 5-9 x0.6, from epoch 10 (step 80) x0.3.
    assert [lr_factor(st, k, 120, 8) for k in (0, 39, 40, 79, 80, 119)] == [1.0, 1.0, 0.6, 0.6, 0.3, 0.3]


def test_lookahead_syncs_every_k_steps_and_resumes():
    p = torch.nn.Parameter(torch.zeros(2))
    opt = Lookahead(torch.optim.SGD([p], lr=1.0), k=3, alpha=0.5)
    g = torch.tensor([1.0, -2.0])
    seen = []
    for _ in range(6):
        p.grad = g.clone()
        opt.step()
        seen.append(p.detach().clone())
    # fast: -g per step; at step 3 the slow weights move half way (-1.5 g) and fast = slow.
    expect = [-g, -2 * g, -1.5 * g, -2.5 * g, -3.5 * g, -1.5 * g + 0.5 * (-3 * g)]
    for a, b in zip(seen, expect, strict=True):
        torch.testing.assert_close(a, b)
    # The LR set on the wrapper reaches the inner optimiser (shared param groups).
    opt.param_groups[0]["lr"] = 0.25
    assert opt.inner.param_groups[0]["lr"] == 0.25
    sd = opt.state_dict()
    q = torch.nn.Parameter(p.detach().clone())
    opt2 = Lookahead(torch.optim.SGD([q], lr=1.0), k=3, alpha=0.5)
    opt2.load_state_dict(sd)
    assert opt2.inner_steps == 6 and opt2.param_groups[0] is opt2.inner.param_groups[0]
    for o, w in ((opt, p), (opt2, q)):
        for _ in range(2):
            w.grad = g.clone()
            o.step()
    torch.testing.assert_close(p.detach(), q.detach())


def test_make_optimizer_kinds(tmp_path, dataset):
    params = [torch.nn.Parameter(torch.zeros(3))]
    for kind, cls in (("adamw", torch.optim.AdamW), ("adam", torch.optim.Adam), ("ranger", Lookahead)):
        cfg = parse_config(config(dataset, tmp_path, optim={"kind": kind, "lr": 0.01})).optim
        opt = make_optimizer(params, cfg)
        assert isinstance(opt, cls) and opt.param_groups[0]["lr"] == 0.01
    assert isinstance(make_optimizer(params, cfg).inner, torch.optim.RAdam) and make_optimizer(params, cfg).k == 6


# -- the loop ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_set_epoch_is_called_each_epoch(tmp_path, dataset, monkeypatch):
    calls = []

    class Recorder(BaselineModel):
        def set_epoch(self, epoch):
            calls.append(epoch)

    monkeypatch.setitem(MODELS, "recorder", Recorder)
    cfg = parse_config(config(dataset, tmp_path / "r", model={"name": "recorder", "params": dict(TINY_MODEL)},
                              schedule={"epochs": 3}))
    train(cfg, max_steps=5)  # 15 instances / batch 4 -> 3 steps per epoch: stops in epoch 2
    assert calls == [0, 1]
    train(cfg)  # the resume tells the model its epoch again
    assert calls == [0, 1, 1, 2]


@pytest.mark.slow
def test_resume_is_bit_exact_with_ranger_and_flat_anneal(tmp_path, dataset):
    blocks = dict(optim={"kind": "ranger", "lr": 3e-3, "lookahead_k": 3},
                  schedule={"epochs": 3, "kind": "flat_anneal", "warmup_steps": 2, "anneal_start": 0.5},
                  augment=[{"name": "jitter", "p": 1.0, "sigma_m": 0.001, "clip_m": 0.005}])
    a = train(parse_config(config(dataset, tmp_path / "full", **blocks)))
    part = parse_config(config(dataset, tmp_path / "part", **blocks))
    assert train(part, max_steps=4)["steps"] == 4  # inside epoch 2, between two Lookahead syncs
    b = train(part)
    assert a["steps"] == b["steps"] == 9 and a["weights_sha256"] == b["weights_sha256"]


def test_models_symmetric_set_reaches_the_augmentation():
    from augment.step import symmetric_mask_torch

    class OnlyBottle(BaselineModel):
        symmetric_ids = frozenset({1})

    batch = {"cls_id": torch.tensor([1, 2, 6]), "handle_visible": torch.tensor([True, True, False])}
    model = OnlyBottle(BaselineModel.Config(**TINY_MODEL))
    assert model.symmetric(batch).tolist() == [True, False, False]
    assert BaselineModel(BaselineModel.Config(**TINY_MODEL)).symmetric(batch).tolist() == [True, True, True]
    assert symmetric_mask_torch(batch).tolist() == [True, True, True]  # the nocsforge_core.categories rule
    assert symmetric_mask_torch({**batch, "symmetric": model.symmetric(batch)}).tolist() == [True, False, False]


# -- recipes and the listing -----------------------------------------------------------------
def test_recipes_select_and_merge(tmp_path):
    data = {"seed": 1, "data": {"n_points": 64, "train": []}, "recipes": {"gpu": {"data": {"batch_size": 60}},
                                                                          "cpu": {"seed": 2}}}
    assert select_recipe(data, "gpu", "f")["data"] == {"n_points": 64, "train": [], "batch_size": 60}
    assert select_recipe(data, None, "f")["seed"] == 2
    with pytest.raises(ConfigError, match="recipes.tpu: unknown recipe"):
        select_recipe(data, "tpu", "f")
    with pytest.raises(ConfigError, match="no 'recipes' block"):
        select_recipe({"seed": 0}, "gpu", "f")


MODEL_CONFIGS = sorted((REPO / "configs" / "models").glob("*.yaml"))


def test_model_configs_are_found():
    # An empty glob would leave test_model_recipes_validate with nothing to check, silently.
    assert [p.stem for p in MODEL_CONFIGS if p.stem in MODELS] == [p.stem for p in MODEL_CONFIGS]
    assert "baseline" in [p.stem for p in MODEL_CONFIGS]


@pytest.mark.parametrize("path", MODEL_CONFIGS, ids=lambda p: p.stem)
def test_model_recipes_validate(path):
    data = yaml.safe_load(path.read_text())
    assert data.get("recipes"), f"{path.name}: no recipes"
    for name, recipe in data["recipes"].items():
        model = recipe.get("model", data.get("model", {})).get("name", "baseline")
        # A recipe naming an unregistered model is a misnamed recipe: fail, do not skip.
        assert model in MODELS, f"{path.name}: recipe {name!r} names model {model!r}, not one of {list(MODELS)}"
        cfg = load_config(path, name)
        assert cfg.model.name == path.stem and (cfg.schedule.epochs >= 1 or cfg.schedule.steps)


def test_models_listing_json(capsys):
    from nocsforge.cli import main

    assert main(["models", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == list(MODELS)
    base = next(r for r in rows if r["name"] == "baseline")
    n = sum(p.numel() for p in BaselineModel(BaselineModel.Config()).parameters())
    assert base["parameters"] == n and base["inputs"] == ["points"] and base["faithful"] in ("yes", "partial")
    assert "mug (handle hidden)" in base["symmetric"]
    assert describe("baseline") == base
    # Each model's recipes in the papers' units (tests/training/test_recipes_in_steps.py checks the figures).
    assert all(r["recipes"] and all(x["batch"] and x["published"]["source"] for x in r["recipes"]) for r in rows)
    sgpa = next(r for r in rows if r["name"] == "sgpa")
    assert next(x for x in sgpa["recipes"] if x["recipe"] == "gpu")["total_steps"] == 120000
    assert main(["models"]) == 0 and f"{n:,}" in capsys.readouterr().out


@pytest.mark.slow
def test_declared_inputs_reach_the_model_in_training_and_predict(tmp_path, dataset, monkeypatch):
    from training.inference import load_checkpoint
    from training.predict import model_inputs, predict_split

    seen = []

    class NeedsAll(BaselineModel):
        needs_rgb = needs_prior = needs_intrinsics = True

        def forward(self, batch):
            B = len(batch["cls_id"])
            assert batch["rgb"].shape == (B, 3, 32, 32) and batch["K"].shape == (B, 3, 3)
            assert batch["prior"].shape == (B, 40, 3) and batch["choose"].shape == batch["points"].shape[:2]
            seen.append(B)
            return super().forward(batch)

    monkeypatch.setitem(MODELS, "needs_all", NeedsAll)
    cfg = parse_config(config(dataset, tmp_path / "run", model={"name": "needs_all", "params": dict(TINY_MODEL)},
                              data={"with_rgb": True, "crop_size": 32, "with_intrinsics": True,
                                    "prior": {"kind": "medoid", "points": 40}}))
    train(cfg, max_steps=2)
    assert seen == [4, 4]
    ckpt = tmp_path / "run" / "checkpoint.pt"
    loaded = load_checkpoint(ckpt)
    model, prior = loaded.model, loaded.prior
    assert prior.shape == (6, 40, 3) and loaded.crop_size == 32 and loaded.n_points == cfg.data.n_points
    assert list((tmp_path / "run" / "priors").glob("*.npz"))  # no cache_dir: cached in out_dir
    paths = predict_split(model, dataset, tmp_path / "pred", split="val", n_points=64,
                          inputs=model_inputs(model, loaded.crop_size, prior), progress=False)
    assert len(paths) == 1 and len(seen) == 3
