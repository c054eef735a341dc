"""Hostile but small inputs to the core loaders: refused quickly, with bounded memory."""
from __future__ import annotations

import pickle
import resource
from collections import OrderedDict

import numpy as np
import pytest

from nocsforge_core import safe_pickle

_HUGE = b"J\xff\xff\xff\x3f"  # BININT 2**30 - 1

# (name, pickle bytes, what the refusal names)
_SIZE_BOMBS = [
    ("bytearray(n)", b"\x80\x04cbuiltins\nbytearray\n" + _HUGE + b"\x85R.", "bytearray"),
    ("ndarray(shape)", b"\x80\x04cnumpy\nndarray\n" + _HUGE + b"\x85R.", "numpy.ndarray"),
    ("ndarray NEWOBJ", b"\x80\x04cnumpy\nndarray\n" + _HUGE + b"\x85\x85\x81.", "numpy.ndarray"),
    ("_reconstruct shape", b"\x80\x04cnumpy._core.multiarray\n_reconstruct\ncnumpy\nndarray\n" + _HUGE
     + b"\x85C\x01b\x87R.", "_reconstruct"),
    ("_reconstruct numpy1", b"\x80\x04cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n" + _HUGE
     + b"\x85C\x01b\x87R.", "_reconstruct"),
]


@pytest.mark.parametrize("name,data,names", _SIZE_BOMBS, ids=[c[0] for c in _SIZE_BOMBS])
def test_size_taking_constructors_are_bounded(name, data, names):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(safe_pickle.UnsafePickleError) as err:
        safe_pickle.loads(data, "bomb.pkl")
    msg = str(err.value)
    assert msg.startswith("bomb.pkl: refused to load") and names in msg and "\n" not in msg
    # ru_maxrss is in KiB on Linux: nothing near the gigabyte asked for was touched
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 64 * 1024


_GENUINE = [
    {"a": np.arange(70000, dtype=np.float64).reshape(700, 100), "b": np.zeros((0, 3), np.uint8)},
    [np.array(["x", "yz"]), np.array([1, "a", None], dtype=object), np.float32(2.5), np.int64(3)],
    (bytearray(b"abc"), bytearray(100000), set([1, 2]), frozenset("ab"), OrderedDict(a=1), 1 + 2j, slice(1, 5)),
    np.ones((4, 4), dtype=[("x", "<f4"), ("y", "<i2")]),
]


@pytest.mark.parametrize("proto", [3, 4, 5])
@pytest.mark.parametrize("i", range(len(_GENUINE)))
def test_genuine_pickles_still_load(i, proto):
    obj = _GENUINE[i]
    back = safe_pickle.loads(pickle.dumps(obj, protocol=proto), "ok.pkl")
    assert _same(back, obj)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return type(a) is type(b) and a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes() \
            if a.dtype != object else list(a) == list(b)
    if isinstance(a, dict):
        return type(a) is type(b) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def _alias_bomb(field: str, levels: int = 9) -> str:
    # 9 levels of 9 aliases: a few hundred bytes that expand to 9**9 strings
    lines = ['a0: &a0 "lol"']
    for i in range(1, levels + 1):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    return "x-anchors:\n" + "\n".join("  " + ln for ln in lines) + f"\n{field}: *a{levels}\n"


def _load_scene(path):
    from datagen.config import load_scene
    return load_scene(path)


def _load_train(path):
    from training.config import load_config
    return load_config(path)


def _load_audit(path):
    from studies.config import load_audit_config
    return load_audit_config(path)


_LOADERS = [("scene", _load_scene, "name"), ("train", _load_train, "name"), ("audit", _load_audit, "name"),
            ("read_yaml", lambda p: __import__("nocsforge_core.errors").errors.read_yaml(p), "anything")]


@pytest.mark.parametrize("kind,load,field", _LOADERS, ids=[c[0] for c in _LOADERS])
def test_yaml_alias_bomb_is_refused_at_load(tmp_path, kind, load, field):
    from nocsforge_core.errors import ConfigError

    path = tmp_path / f"{kind}.yaml"
    path.write_text(_alias_bomb(field))
    with pytest.raises(ConfigError) as err:
        load(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: refused") and "alias" in msg and "\n" not in msg


def test_recursive_yaml_is_refused(tmp_path):
    from nocsforge_core.errors import ConfigError, read_yaml

    path = tmp_path / "loop.yaml"
    path.write_text("a: &a [1, *a]\n")
    with pytest.raises(ConfigError, match="recursive YAML"):
        read_yaml(path)


def test_aliases_of_a_sane_size_still_load(tmp_path):
    from nocsforge_core.errors import read_yaml

    path = tmp_path / "ok.yaml"
    path.write_text("base: &b {x: 1, y: [1, 2, 3]}\none: *b\ntwo: {<<: *b, x: 2}\n")
    assert read_yaml(path) == {"base": {"x": 1, "y": [1, 2, 3]}, "one": {"x": 1, "y": [1, 2, 3]},
                               "two": {"x": 2, "y": [1, 2, 3]}}


@pytest.mark.parametrize("value", ["z" * 100_000, ["w" * 50] * 5_000, {f"k{i}": [i] * 30 for i in range(3_000)}],
                         ids=["long string", "long list", "big mapping"])
def test_the_error_formatter_caps_a_shown_value(value):
    from pydantic import BaseModel, ConfigDict, ValidationError

    from nocsforge_core.errors import format_validation_error

    class M(BaseModel):
        model_config = ConfigDict(extra="forbid")
        count: int = 0

    with pytest.raises(ValidationError) as err:
        M.model_validate({"count": value})
    text = format_validation_error(err.value, M, "big.yaml")
    assert text.splitlines()[0] == "big.yaml: invalid configuration"
    assert all(len(line) < 400 for line in text.splitlines()) and "(got " in text


def test_yaml_with_a_control_character_is_still_a_config_error():
    from nocsforge_core.errors import ConfigError, parse_yaml

    with pytest.raises(ConfigError, match=r"^x.yaml: not valid YAML: unacceptable character #x0000"):
        parse_yaml("\x00name: a\n", "x.yaml")


# Issue 27: the YAML budgets have a default and an override; a huge file is refused before it is read.
@pytest.mark.parametrize("kind,load,field", _LOADERS, ids=[c[0] for c in _LOADERS])
def test_a_yaml_file_over_the_size_budget_is_refused_before_parsing(tmp_path, monkeypatch, kind, load, field):
    from nocsforge_core.errors import ConfigError

    path = tmp_path / f"{kind}.yaml"
    path.write_text(f"{field}: x\n" + "# padding\n" * 120_000)  # 1.2 MB of comments
    with pytest.raises(ConfigError) as err:
        load(path)
    msg = str(err.value)
    assert msg == (f"{path}: refused: {path.stat().st_size} bytes of YAML, more than the 1048576 a "
                   f"{'config file' if kind == 'read_yaml' else msg.split(' a ', 1)[1].split(' may')[0]} may have "
                   f"(NOCSFORGE_MAX_YAML_BYTES raises the limit)")
    monkeypatch.setenv("NOCSFORGE_MAX_YAML_BYTES", str(2 << 20))
    if kind == "read_yaml":
        assert load(path) == {field: "x"}


@pytest.mark.parametrize("setting, ok", [("150", False), ("100000", True), ("", True)])
def test_the_node_budget_can_be_overridden(tmp_path, monkeypatch, setting, ok):
    from nocsforge_core.errors import ConfigError, read_yaml

    path = tmp_path / "big.yaml"
    path.write_text("values: [" + ", ".join(["1"] * 200) + "]\n")  # 202 nodes
    monkeypatch.setenv("NOCSFORGE_MAX_YAML_NODES", setting)
    if ok:
        assert len(read_yaml(path)["values"]) == 200
    else:
        with pytest.raises(ConfigError, match="more than 150 values"):
            read_yaml(path)


@pytest.mark.parametrize("setting", ["lots", "-5", "0", "1.5"])
def test_a_bad_budget_override_is_one_config_error(tmp_path, monkeypatch, setting):
    from nocsforge_core.errors import ConfigError, read_yaml

    path = tmp_path / "a.yaml"
    path.write_text("a: 1\n")
    monkeypatch.setenv("NOCSFORGE_MAX_YAML_BYTES", setting)
    with pytest.raises(ConfigError, match=r"environment variable NOCSFORGE_MAX_YAML_BYTES=.*expected a positive "
                                          r"integer \(default 1048576\)"):
        read_yaml(path)
