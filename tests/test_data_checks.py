"""Data and evaluation configs that can only give nothing or a wrong result are refused at start
naming the key; depth files and list lines that would decode to wrong metres are refused naming
the file (and line)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from depthnet.config_checks import ConfigError, output_path
from depthnet.data import DataError, build_dataset, list_datasets
from depthnet.data import fixtures as fx
from depthnet.data.augment import build_augment
from depthnet.data.checks import check_augment_config, check_data_config
from depthnet.evaluation.protocol import EvalProtocol

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def data_cfg(name: str, *overrides: str):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base=None):
        return compose(config_name=None, overrides=[f"+data={name}", *overrides]).data


def eval_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose("eval", overrides=["data=synthetic", "ckpt_path=x.pt", *overrides])
    return OmegaConf.to_container(cfg.eval, resolve=True), cfg.data


# ----------------------------------------------------------------------------- the data config


@pytest.mark.parametrize("name", list_datasets())
def test_every_shipped_data_config_passes(name):
    for split in ("train", "val", "test"):
        check_data_config(data_cfg(name), split)


@pytest.mark.parametrize(
    "name, override, key",
    [
        (
            "synthetic",
            ["data.min_depth=5", "data.max_depth=1"],
            "data.min_depth=5 must be below data.max_depth=1",
        ),
        ("nyu", ["data.min_depth=10", "data.max_depth=10"], "data.min_depth=10 must be below"),
        ("synthetic", ["data.min_depth=0"], "data.min_depth must be a finite number > 0"),
        ("synthetic", ["data.max_depth=.inf"], "data.max_depth must be a finite number"),
        ("synthetic", ["data.num_train=-3"], "data.num_train must be an integer >= 0"),
        ("synthetic", ["data.num_test=2.5"], "data.num_test must be an integer"),
        ("synthetic", ["data.augment.hflip=2"], "data.augment.hflip is a probability"),
        ("synthetic", ["data.augment.hflip=true"], "data.augment.hflip is a probability"),
        ("nyu", ["data.augment.color.p=-0.1"], "data.augment.color.p is a probability"),
        ("nyu", ["data.augment.cutdepth_p=1.5"], "data.augment.cutdepth_p is a probability"),
        ("nyu", ["data.augment.cutdepth_max_width=0"], "data.augment.cutdepth_max_width"),
        ("nyu", ["data.augment.rotate_deg=-2.5"], "data.augment.rotate_deg"),
        ("nyu", ["data.augment.crop_height=-448"], "data.augment.crop_height"),
        ("nyu", ["data.augment.color.gamma=[1.1,0.9]"], "data.augment.color.gamma = [1.1, 0.9]"),
        ("nyu", ["data.augment.color.brightness=[-1,1]"], "data.augment.color.brightness[0]"),
        ("nyu", ["data.val.fraction=2"], "data.val.fraction"),
        ("nyu", ["data.val.max_samples=0"], "data.val.max_samples"),
        ("nyu", ["data.focal=-518.8579"], "data.focal"),
        ("folder", ["data.depth_scale=0"], "data.depth_scale"),
        ("nyu_densedepth", ["data.u8_depth_max=-10"], "data.u8_depth_max"),
        ("synthetic", ["data.height=0"], "data.height"),
    ],
)
def test_impossible_data_values_name_the_key(name, override, key):
    with pytest.raises(ConfigError) as err:
        check_data_config(data_cfg(name, *override), "train")
    assert key in str(err.value)


def test_an_empty_split_is_refused_only_for_that_split():
    cfg = data_cfg("synthetic", "data.num_val=0")
    check_data_config(cfg, "train")
    with pytest.raises(ConfigError, match="data.num_val=0: the val split would be empty"):
        check_data_config(cfg, "val")


def test_build_augment_refuses_a_probability_outside_0_1():
    """Before: hflip=2 flipped every sample (the chance draw is always < 2), silently."""
    with pytest.raises(ConfigError, match="data.augment.hflip is a probability"):
        build_augment(data_cfg("synthetic", "data.augment.hflip=2").augment)
    with pytest.raises(ConfigError, match=r"data.augment.color.p is a probability: .*got 1.5"):
        check_augment_config({"color": {"p": 1.5}})
    # probabilities of blocks other helpers add (any ``p`` / ``*_p`` key, at any depth)
    with pytest.raises(ConfigError, match="data.augment.gamma_jitter.p"):
        check_augment_config({"gamma_jitter": {"p": 3}})
    assert build_augment({"hflip": 0.0, "color": None, "rotate_deg": 0}) is None


def test_output_path_checks_without_creating(tmp_path):
    assert (
        output_path(tmp_path / "new" / "deeper" / "x.yaml", "--out") == tmp_path / "new" / "deeper" / "x.yaml"
    )
    assert not (tmp_path / "new").exists()
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match=r"--out: cannot write .*f/x\.yaml: .*f is a file"):
        output_path(tmp_path / "f" / "x.yaml", "--out")
    with pytest.raises(ConfigError, match="exists and is not a folder"):
        output_path(tmp_path / "f", "--out", directory=True)


# ----------------------------------------------------------------------------- the eval config


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["eval.min_depth=5", "eval.max_depth=1"], "eval.min_depth=5 must be below eval.max_depth=1"),
        (["eval.min_depth=0"], "eval.min_depth must be a finite number > 0"),
        (["data.min_depth=5", "data.max_depth=1"], "data.min_depth=5 must be below data.max_depth=1"),
        (["eval.batch_size=0"], "eval.batch_size"),
        (["eval.num_workers=-1"], "eval.num_workers"),
        (["eval.error_bins=0"], "eval.error_bins"),
        (["eval.flip_tta=yes"], "eval.flip_tta must be true or false"),
        (["eval.split=dev"], "eval.split must be one of train, val, test"),
        (["eval.crop=kitti"], "eval.crop: unknown crop"),
        (["eval.figure_indices=[0,-1]"], "eval.figure_indices[1]"),
        (["eval.sensitivity=true", "eval.sensitivity_scenarios=[fog]"], "unknown scenario(s) ['fog']"),
        (["eval.sensitivity=true", "+eval.sensitivity_params.blur.sigma=-1"], "blur sigma"),
        (["eval.sensitivity=true", "+eval.sensitivity_params.occlusion.area=2"], "occlusion area"),
        (
            ["eval.sensitivity=true", "+eval.sensitivity_params.brightness.gain=2"],
            "no parameter(s) ['gain']",
        ),
        (["data.num_test=0"], "data.num_test=0"),
    ],
)
def test_impossible_eval_values_name_the_key(overrides, key):
    ev, data = eval_cfg(*overrides)
    with pytest.raises(ConfigError) as err:
        EvalProtocol.from_config(ev, data)
    assert key in str(err.value)


def test_eval_calibration_file_errors_name_the_key(tmp_path):
    ev, data = eval_cfg(f"eval.calibration={tmp_path / 'none.yaml'}")
    with pytest.raises(ConfigError, match=r"eval.calibration: .*none\.yaml: cannot read"):
        EvalProtocol.from_config(ev, data)
    (tmp_path / "bad.yaml").write_text("c_o: abc\nc_s: 1\n")
    ev, data = eval_cfg(f"eval.calibration={tmp_path / 'bad.yaml'}")
    with pytest.raises(ConfigError, match=r"eval.calibration: .*bad\.yaml: field 'c_o'"):
        EvalProtocol.from_config(ev, data)


def test_default_eval_config_passes():
    ev, data = eval_cfg("eval.sensitivity=true", "+eval.sensitivity_params.blur.sigma=3.0")
    p = EvalProtocol.from_config(ev, data)
    assert (p.min_depth, p.max_depth) == (1e-3, 10.0)


# ----------------------------------------------------------------------------- depth encodings


def _folder(root: Path, depth_png: np.ndarray, list_text: str | None = None) -> Path:
    rgb, _ = fx.frames(1, 48, 64)[0]
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    cv2.imwrite(str(root / "rgb" / "f0.png"), rgb[:, :, ::-1])
    cv2.imwrite(str(root / "depth" / "f0.png"), depth_png)
    if list_text is not None:
        (root / "test.txt").write_text(list_text)
    return root


def test_8bit_depth_png_with_a_millimetre_scale_is_refused(tmp_path):
    """Before: read as 0..0.255 m (abs rel ~59 against a 0..10 m truth), no warning."""
    _, depth = fx.frames(1, 48, 64)[0]
    u8 = np.clip(np.rint(depth / 10.0 * 255), 0, 255).astype(np.uint8)  # 0..255 = 0..10 m
    root = _folder(tmp_path / "u8", u8)
    ds = build_dataset(data_cfg("folder", f"data.root={root}"), "test")
    with pytest.raises(DataError) as err:
        ds[0]
    msg = str(err.value)
    assert str(root / "depth" / "f0.png") in msg and "data.depth_scale=0.001" in msg and "0.255 m" in msg
    good = build_dataset(data_cfg("folder", f"data.root={root}", f"data.depth_scale={10 / 255}"), "test")[0]
    valid = good["depth"][0] > 0
    np.testing.assert_allclose(good["depth"][0][valid].numpy(), depth[valid.numpy()], atol=10 / 255)
    # 16-bit millimetres, the default scale: read as before
    root16 = _folder(tmp_path / "u16", np.rint(depth * 1000).astype(np.uint16))
    mm = build_dataset(data_cfg("folder", f"data.root={root16}"), "test")[0]["depth"][0]
    assert 0 < float(mm.max()) <= 10.0


@pytest.mark.parametrize(
    "line, message",
    [
        ("rgb/f0.png depth/f0.png -518.8579", "line 2: the focal length must be a positive number of pixels"),
        ("rgb/f0.png depth/f0.png 0", "line 2: the focal length must be a positive"),
        ("rgb/f0.png depth/f0.png nan", "line 2: the focal length must be a positive"),
        (
            "rgb/f0.png depth/f0.png 518.8579 extra",
            "line 2: expected '<rgb> <depth> [focal]' (3 columns at most",
        ),
        ("rgb/my f0.png depth/f0.png", "line 2: focal column is not a number: 'depth/f0.png' (paths cannot"),
    ],
)
def test_bad_list_lines_name_file_and_line(tmp_path, line, message):
    _, depth = fx.frames(1, 48, 64)[0]
    root = _folder(tmp_path, np.rint(depth * 1000).astype(np.uint16), f"# a comment\n{line}\n")
    with pytest.raises(DataError) as err:
        build_dataset(data_cfg("folder", f"data.root={root}", "data.test_list=test.txt"), "test")
    assert f"{root / 'test.txt'} {message}" in str(err.value)


def test_list_file_that_is_not_utf8_names_file_and_line(tmp_path):
    _, depth = fx.frames(1, 48, 64)[0]
    root = _folder(tmp_path, np.rint(depth * 1000).astype(np.uint16))
    (root / "test.txt").write_bytes("rgb/f0.png depth/f0.png\n".encode("utf-16"))
    cfg = data_cfg("folder", f"data.root={root}", "data.test_list=test.txt")
    with pytest.raises(DataError, match=r"test\.txt: not a UTF-8 text list"):
        build_dataset(cfg, "test")
    (root / "test.txt").write_bytes(b"rgb/f0.png depth/f0.png\nrgb/f\xe9.png depth/f0.png\n")  # latin-1
    with pytest.raises(DataError, match=r"test\.txt line 2: not UTF-8 text"):
        build_dataset(cfg, "test")
    (root / "test.txt").write_bytes("\ufeffrgb/f0.png depth/f0.png 500\r\n".encode())  # BOM + CRLF: fine
    ds = build_dataset(cfg, "test")
    assert len(ds) == 1 and ds[0]["focal"] == 500.0
