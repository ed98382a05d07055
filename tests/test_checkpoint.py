"""One checkpoint format: atomic writes, weights_only loading, prefix stripping, clear errors."""

import os

import pytest
import torch

import depthnet
from depthnet.checkpoint import load_checkpoint, model_checkpoint, save_checkpoint, strip_prefixes
from depthnet.models import build_model
from depthnet.models.pretrained import from_pretrained


def test_round_trip_rebuilds_model_from_checkpoint_alone(tmp_path):
    torch.manual_seed(0)
    model = build_model("depthnet_b0", max_depth=7.5).eval()
    path = save_checkpoint(tmp_path / "ck" / "last.pt", model_checkpoint(model, step=3))
    assert path.exists() and not list(path.parent.glob("*.tmp"))
    raw = torch.load(path, weights_only=True)  # readable with weights_only
    assert raw["format"] == "depthnet-checkpoint" and raw["step"] == 3 and "version" in raw
    loaded = from_pretrained(path)
    assert loaded.config.max_depth == 7.5 and loaded.config.name == "depthnet_b0"
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        assert torch.equal(loaded(x), model(x))


def test_a_checkpoint_of_an_older_version_with_model_config_extra_loads(tmp_path):
    model = build_model("depthnet_b0")
    state = model_checkpoint(model)
    state["model_config"]["extra"] = {}  # a field ModelConfig no longer has
    loaded = from_pretrained(save_checkpoint(tmp_path / "old.pt", state))
    assert loaded.config == model.config


def test_prefixes_are_stripped(tmp_path):
    model = build_model("glpdepth_b0")
    state = model_checkpoint(model)
    state["model"] = {f"module._orig_mod.{k}": v for k, v in state["model"].items()}
    save_checkpoint(tmp_path / "c.pt", state)
    loaded = from_pretrained(tmp_path / "c.pt")
    assert set(loaded.state_dict()) == set(model.state_dict())
    assert strip_prefixes({"module.a.b": 1, "_orig_mod.c": 2}) == {"a.b": 1, "c": 2}


def test_other_architecture_lists_mismatched_keys(tmp_path):
    state = model_checkpoint(build_model("glpdepth_b0"))
    state["model_config"] = build_model("depthnet_b0").config.to_dict()
    save_checkpoint(tmp_path / "wrong.pt", state)
    with pytest.raises(ValueError, match="missing keys .*decoder.aspp") as e:
        from_pretrained(tmp_path / "wrong.pt")
    assert "unexpected keys" in str(e.value) and "wrong.pt" in str(e.value)


def test_shape_mismatch_is_named(tmp_path):
    state = model_checkpoint(build_model("depthnet_b0"))
    state["model_config"] = build_model("depthnet_b0", decoder_channels=32).config.to_dict()
    save_checkpoint(tmp_path / "s.pt", state)
    with pytest.raises(ValueError, match="shape mismatches"):
        from_pretrained(tmp_path / "s.pt")


def test_bad_files_get_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "garbage.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot read checkpoint .*garbage.pt"):
        load_checkpoint(tmp_path / "garbage.pt")
    torch.save(build_model("depthnet_b0").encoder.state_dict(), tmp_path / "mit_b0.pth")
    with pytest.raises(ValueError, match="not a depthnet checkpoint"):
        load_checkpoint(tmp_path / "mit_b0.pth")
    good = save_checkpoint(tmp_path / "good.pt", model_checkpoint(build_model("depthnet_b0")))
    data = good.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="trunc.pt"):
        load_checkpoint(tmp_path / "trunc.pt")


def test_failed_write_keeps_previous_checkpoint(tmp_path):
    path = save_checkpoint(tmp_path / "last.pt", {"model": {}, "model_config": {}, "step": 1})

    class Boom:
        def __reduce__(self):
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        save_checkpoint(path, {"model": {}, "model_config": {}, "step": 2, "x": Boom()})
    assert torch.load(path, weights_only=True)["step"] == 1
    assert not list(tmp_path.glob(".*tmp"))


def test_written_file_is_readable_by_others_and_carries_the_writers_version(tmp_path):
    """mkstemp creates 0600 files: the checkpoint gets the umask's usual mode instead, so another
    service user (a ground station) can read it; re-saving a loaded checkpoint restamps it."""
    umask = os.umask(0o022)
    try:
        path = save_checkpoint(tmp_path / "m.pt", {"model": {}, "model_config": {}, "version": "0.0.0-old"})
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o644
    assert torch.load(path, weights_only=True)["version"] == depthnet.__version__
