"""Scene YAML validation: wrong keys and values fail at load time, naming the key."""
import pytest

from datagen.config import DEFAULT_SCENE, ConfigError, load_scene, scene_from_dict


def test_default_scene_loads():
    cfg = load_scene(DEFAULT_SCENE)
    assert cfg.name == "default"
    assert cfg.camera.width == 640 and cfg.camera.height == 480
    assert set(cfg.objects.categories) == {"bottle", "bowl", "camera", "can", "laptop", "mug"}


def test_unknown_key_names_key_and_allowed_keys():
    with pytest.raises(ConfigError) as e:
        scene_from_dict({"objects": {"cuont": [1, 2]}}, "x.yaml")
    msg = str(e.value)
    assert "x.yaml" in msg and "objects.cuont" in msg and "'count'" in msg


def test_bad_value_names_key_and_allowed_values():
    with pytest.raises(ConfigError) as e:
        scene_from_dict({"objects": {"source": "shapenet"}}, "y.yaml")
    msg = str(e.value)
    assert "objects.source" in msg and "'builtin'" in msg and "'folders'" in msg


@pytest.mark.parametrize("data,key", [
    ({"objects": {"count": [5, 2]}}, "objects.count"),
    ({"objects": {"categories": {"teapot": 1.0}}}, "objects.categories"),
    ({"objects": {"diagonal_m": {"mug": [0.2, -1]}}}, "objects.diagonal_m"),
    ({"camera": {"intrinsics": {"fx": 500, "fy": 500}}}, "camera.intrinsics"),
    ({"lights": {"directional": [0, 20]}}, "lights.directional"),
    ({"output": {"val_fraction": 1.5}}, "output.val_fraction"),
    ({"objects": {"source": "folders"}}, "objects"),
])
def test_bad_values(data, key):
    with pytest.raises(ConfigError) as e:
        scene_from_dict(data, "z.yaml")
    assert key in str(e.value)


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_scene(tmp_path / "nope.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("objects: [unclosed")
    with pytest.raises(ConfigError, match="bad.yaml"):
        load_scene(p)
    p.write_text("- a list\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_scene(p)


def test_folder_entries_are_validated_at_load_time():
    with pytest.raises(ConfigError) as e:
        scene_from_dict({"objects": {"source": "folders", "folders": [{"path": "m", "layuot": "plain"}]}}, "f.yaml")
    assert "objects.folders.0.layuot" in str(e.value) and "'layout'" in str(e.value)
    with pytest.raises(ConfigError) as e:
        scene_from_dict({"backgrounds": {"source": "folders", "folders": [{"path": "b", "layout": "kinect"}]}}, "f.yaml")
    assert "backgrounds.folders.0.layout" in str(e.value) and "'paired'" in str(e.value)


def test_augment_blocks_are_validated_at_load_time():
    with pytest.raises(ConfigError, match="shape_augment"):
        scene_from_dict({"shape_augment": [{"name": "box_scael", "p": 0.5}]}, "a.yaml")
    with pytest.raises(ConfigError, match="shape steps only"):
        scene_from_dict({"shape_augment": [{"name": "jitter"}]}, "a.yaml")
    cfg = scene_from_dict({"shape_augment": [{"name": "box_scale", "p": 1.0}],
                           "output": {"depth_sensor": [{"name": "depth", "model": "gaussian"}]}}, "a.yaml")
    assert cfg.shape_augment[0]["name"] == "box_scale"


NAN, INF = float("nan"), float("inf")


def _sensor(model, **params):
    return {"output": {"depth_sensor": [{"name": "depth", "model": model, "p": 1.0, "params": params}]}}


# Issue 27: values the renderer, the compositor or a sensor model would reject. Each skipped
# every frame at render time (error:OverflowError / ValueError, nothing_visible, no_placement);
# now each is a config error at load naming the key.
@pytest.mark.parametrize("data, key, says", [
    (_sensor("gaussian", sigma_m=-1), "output.depth_sensor[0] (depth gaussian)", "sigma_m must lie in [0.0, inf]"),
    (_sensor("tof", noise_base_m=-0.1), "output.depth_sensor[0] (depth tof)", "noise_base_m"),
    (_sensor("structured_light", window=4), "output.depth_sensor[0] (depth structured_light)", "odd integer"),
    (_sensor("dropout", p=1.5), "output.depth_sensor[0] (depth dropout)", "p must lie in [0.0, 1.0]"),
    (_sensor("edge_dropout", width_px=0), "output.depth_sensor[0] (depth edge_dropout)", "width_px"),
    ({"camera": {"width": 640, "height": 480, "intrinsics": {"fx": 577.5, "fy": 577.5, "cx": 1e5, "cy": 240}}},
     "camera", "cx=100000.0 is far outside the 640x480 image"),
    ({"camera": {"intrinsics": {"fx": 577.5, "fy": 577.5, "cx": 320, "cy": -5000}}}, "camera", "cy=-5000.0 is far outside"),
    ({"lights": {"ambient": [NAN, NAN]}}, "lights.ambient", "finite"),
    ({"lights": {"directional_intensity": [1, INF]}}, "lights.directional_intensity", "finite"),
    ({"harmonize": {"blur_sigma_px": [NAN, 1]}}, "harmonize.blur_sigma_px", "finite"),
    ({"placement": {"margin_m": INF}}, "placement.margin_m", "finite"),
    ({"render": {"occlusion_tolerance_m": NAN}}, "render.occlusion_tolerance_m", "finite"),
    ({"objects": {"distractor_diagonal_m": [-0.2, -0.1]}}, "objects.distractor_diagonal_m", "positive metres"),
    ({"camera": {"width": 96, "height": 72}, "placement": {"image_margin_px": 40}}, "placement.image_margin_px=40",
     "leaves no room in the 96x72 image"),
    ({"camera": {"width": 96, "height": 72}, "render": {"min_visible_pixels": 7000}}, "render.min_visible_pixels=7000",
     "more than the 96x72 image holds (6912)"),
])
def test_render_time_rejections_are_load_errors(data, key, says):
    with pytest.raises(ConfigError) as e:
        scene_from_dict(data, "s.yaml")
    msg = str(e.value)
    assert msg.startswith("s.yaml") and key in msg and says in msg, msg


@pytest.mark.parametrize("model", ["gaussian", "multiplicative", "quantize", "dropout", "structured_light", "tof",
                                   "edge_dropout", "projector_shadow"])
def test_every_depth_model_with_its_defaults_loads(model):
    assert scene_from_dict(_sensor(model), "s.yaml").output.depth_sensor[0]["model"] == model


@pytest.mark.parametrize("intrinsics", ["camera", "real", {"fx": 577.5, "fy": 577.5, "cx": 900, "cy": 60}])
def test_off_centre_principal_points_that_render_still_load(intrinsics):
    # the named K at a small size (the release's K, cropped); 55 deg off-axis still makes frames
    assert scene_from_dict({"camera": {"width": 160, "height": 120, "intrinsics": intrinsics}}, "s.yaml")


def test_a_render_time_rejection_is_refused_before_a_run(tmp_path, capsys):
    from nocsforge.cli import main

    scene = tmp_path / "s.yaml"
    scene.write_text("output:\n  depth_sensor: [{name: depth, model: gaussian, p: 1.0, params: {sigma_m: -0.01}}]\n")
    rc = main(["generate", "--scene", str(scene), "--out", str(tmp_path / "o"), "--frames", "2"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and "sigma_m must lie in" in err and str(scene) in err
    assert not (tmp_path / "o").exists()
