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
