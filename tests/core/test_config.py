"""The one strict base, formatter, validator and loader of configs (nocsforge_core.config)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
from pydantic import ConfigDict, ValidationError

from nocsforge_core.config import StrictModel, deep_merge, load_model, validate_model
from nocsforge_core.errors import ConfigError, format_validation_error

REPO = Path(__file__).resolve().parents[2]


class Inner(StrictModel):
    size: int = 1


class Outer(StrictModel):
    name: str
    inner: Inner = Inner()


class Frozen(StrictModel):
    model_config = ConfigDict(frozen=True)
    x: int = 0


def test_the_strict_base_refuses_unknown_keys_and_keeps_frozen_subclasses_frozen():
    with pytest.raises(ValidationError):
        Outer(name="a", typo=1)
    with pytest.raises(ValidationError):
        Frozen(y=1)
    with pytest.raises(ValidationError):
        Frozen().x = 1
    o = Outer(name="a")
    o.name = "b"  # not frozen: stays mutable
    assert Frozen.model_config["extra"] == "forbid" and Frozen.model_config["frozen"]


def test_validate_model_names_the_source_and_each_bad_key():
    with pytest.raises(ConfigError) as e:
        validate_model(Outer, {"inner": {"size": "x", "colour": 1}}, "f.yaml", "thing")
    assert str(e.value).splitlines() == [
        "f.yaml: invalid thing",
        "  - name: required key is missing",
        "  - inner.size: Input should be a valid integer, unable to parse string as an integer (got 'x')",
        "  - unknown key 'inner.colour'; allowed keys: ['size']",
    ]
    with pytest.raises(ConfigError, match=r"^f.yaml: expected a mapping of blocks, got list$"):
        validate_model(Outer, [1], "f.yaml", not_mapping="expected a mapping of blocks")


def test_the_inline_layout_is_one_line():
    try:
        Inner(size="x", other=2)
    except ValidationError as err:
        assert format_validation_error(err, Inner, "params.", style="inline") == (
            "params.size: Input should be a valid integer, unable to parse string as an integer; "
            "params.other: Extra inputs are not permitted")


def test_load_model_reads_validates_and_falls_back_to_builtin_files(tmp_path, monkeypatch):
    f = tmp_path / "o.yaml"
    f.write_text("name: a\ninner: {size: 3}\n")
    assert load_model(Outer, f).inner.size == 3
    (tmp_path / "empty.yaml").write_text("")
    with pytest.raises(ConfigError, match="got NoneType"):
        load_model(Outer, tmp_path / "empty.yaml")
    assert load_model(Inner, tmp_path / "empty.yaml", empty={}).size == 1
    with pytest.raises(ConfigError, match="thing file not found"):
        load_model(Outer, tmp_path / "missing.yaml", file_kind="thing file")
    monkeypatch.chdir(tmp_path)  # no scenes/ here: the built-in scene is read
    from datagen.config import SceneConfig

    assert load_model(SceneConfig, "scenes/default.yaml", empty={}).name


def test_the_smoke_study_loads_from_another_directory(tmp_path, monkeypatch):
    from studies.config import load_audit_config

    monkeypatch.chdir(tmp_path)
    assert not Path("configs").exists()
    with pytest.warns(UserWarning, match="fewer than 3 seeds"):
        cfg = load_audit_config("configs/studies/study_smoke.yaml")
    assert cfg.name == "study_smoke" and os.fspath(cfg.sources[0].generate.scene) == "scenes/default.yaml"


def test_deep_merge_merges_mappings_and_replaces_the_rest():
    base = {"a": {"b": 1, "c": [1, 2]}, "d": 1}
    assert deep_merge(base, {"a": {"c": [3]}, "e": {"f": 1}}) == {"a": {"b": 1, "c": [3]}, "d": 1, "e": {"f": 1}}
    assert base == {"a": {"b": 1, "c": [1, 2]}, "d": 1}  # the base is not changed
