"""Trained networks shared the Hugging Face Hub way: ``save_pretrained`` / ``from_pretrained``
round trip (bit-exact), config.json, the model card (front matter, the metrics of a real
results.json, the recipe of the checkpoint's resolved config, the licence note), ``torch.hub.load``
from the repository root, ``depthnet export format=pretrained`` through the real CLI, refusals."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from safetensors import safe_open
from train_utils import make_cfg, state_dicts_equal

import depthnet
from depthnet.checkpoint import model_checkpoint, save_checkpoint
from depthnet.export.exporter import run_export
from depthnet.models import DepthNetwork, build_model, is_pretrained_dir, list_models
from depthnet.models.card import SEGFORMER_LICENSE
from depthnet.models.hub import CARD_NAME, CONFIG_NAME, WEIGHTS_NAME
from depthnet.models.pretrained import export_pretrained, from_pretrained
from depthnet.tables import COLUMNS, METRIC_KEYS
from depthnet.training.resume import resolved_config

ROOT = Path(__file__).resolve().parents[1]
X = torch.rand(2, 3, 64, 96)


def perturbed(name: str, **overrides) -> DepthNetwork:
    """A network whose BatchNorm running statistics are not the defaults (a round trip must keep buffers)."""
    torch.manual_seed(0)
    model = build_model(name, **overrides)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.normal_()
            m.running_var.uniform_(0.5, 2.0)
            m.num_batches_tracked.fill_(7)
    return model.eval()


def recipe(tmp_path: Path, *overrides: str) -> dict:
    """The resolved training config a checkpoint carries (configs/train.yaml composed for real)."""
    cfg = make_cfg(tmp_path / "run", *overrides)
    GlobalHydra.instance().clear()
    return resolved_config(cfg)


def card_parts(folder: Path) -> tuple[dict, str]:
    text = (folder / CARD_NAME).read_text()
    assert text.startswith("---\n")
    front, body = text[4:].split("\n---\n", 1)
    return yaml.safe_load(front), body


def flat(text: str) -> str:
    """Markdown paragraphs as one line each (a line break inside a paragraph is a space)."""
    return " ".join(text.split())


def metrics_row(body: str) -> dict[str, str]:
    """The card's metrics table as {header: cell}."""
    lines = [ln for ln in body.splitlines() if ln.startswith("|")]
    header, _, row = lines[:3]
    cells = lambda ln: [c.strip() for c in ln.strip("|").split("|")]  # noqa: E731
    return dict(zip(cells(header), cells(row)))


@pytest.fixture(scope="module")
def b0_run(tmp_path_factory):
    """A depthnet_b0 checkpoint with the resolved quickstart config, and the results.json the real
    evaluator writes for it (2 synthetic test frames at 64x96)."""
    tmp = tmp_path_factory.mktemp("run")
    torch.manual_seed(0)
    model = build_model("depthnet_b0", decoder_channels=32, drop_path_rate=0.0).eval()
    config = recipe(tmp, "model.pretrained=/data/weights/mit_b0.pth")
    ckpt = tmp / "best.pt"
    save_checkpoint(
        ckpt,
        model_checkpoint(
            model, config=config, step=6, epoch=1, best_metric=0.4321, best_step=4, monitor="abs_rel"
        ),
    )
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(
            "eval",
            overrides=[
                f"ckpt_path={ckpt}",
                "data=synthetic",
                "data.height=64",
                "data.width=96",
                "data.num_test=2",
                "eval.figures=false",
                f"eval.out_dir={tmp / 'eval'}",
                f"paths.root_dir={tmp}",
                f"paths.output_dir={tmp / 'eval'}",
            ],
        )
    from depthnet.evaluation import evaluate

    evaluate(cfg)
    return model, ckpt, config, tmp / "eval" / "results.json"


# ----------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("name", ["depthnet_b0", "glpdepth_b0"])
def test_save_load_round_trip_is_bit_exact(name, tmp_path):
    model = perturbed(name, max_depth=8.0)
    folder = model.save_pretrained(tmp_path / "saved")
    assert sorted(p.name for p in folder.iterdir()) == sorted([CARD_NAME, CONFIG_NAME, WEIGHTS_NAME])
    assert is_pretrained_dir(folder)
    loaded = depthnet.from_pretrained(folder)
    assert type(loaded) is DepthNetwork and not loaded.training
    a, b = model.state_dict(), loaded.state_dict()
    assert not state_dicts_equal(a, b)
    assert all(a[k].dtype == b[k].dtype for k in a)
    assert loaded.config == model.config
    with torch.no_grad():
        assert torch.equal(model(X), loaded(X))


def test_config_json_is_the_model_config_and_the_weights_are_safetensors(tmp_path):
    model = perturbed("depthnet_b0", decoder_channels=32, aspp_rates=(1, 3), max_depth=6.5)
    folder = model.save_pretrained(tmp_path / "saved")
    config = json.loads((folder / CONFIG_NAME).read_text())
    assert config == model.config.to_dict()
    assert config["decoder_channels"] == 32 and config["aspp_rates"] == [1, 3] and config["max_depth"] == 6.5
    with safe_open(str(folder / WEIGHTS_NAME), framework="pt") as f:
        assert f.metadata()["format"] == "pt"
        assert set(f.keys()) == set(model.state_dict())


def test_import_depthnet_is_torch_free_and_from_pretrained_is_lazy(tmp_path):
    perturbed("depthnet_b0").save_pretrained(tmp_path / "saved")
    code = (
        "import sys, depthnet; before = 'torch' in sys.modules; "
        f"net = depthnet.from_pretrained({str(tmp_path / 'saved')!r}); "
        "print(before, type(net).__name__, 'from_pretrained' in dir(depthnet))"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["False", "DepthNetwork", "True"]
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        depthnet.nope  # noqa: B018


# ----------------------------------------------------------------------------- the model card
def test_model_card_front_matter_metrics_and_recipe(b0_run, tmp_path):
    model, ckpt, config, results_path = b0_run
    folder = export_pretrained(ckpt, tmp_path / "hub", results=results_path)
    front, body = card_parts(folder)
    assert front["library_name"] == "depthnet" and front["pipeline_tag"] == "depth-estimation"
    assert "depth-estimation" in front["tags"]
    # the encoder started from SegFormer's ImageNet weights: their licence, not MIT
    assert front["license"] == "other" and front["license_link"] == SEGFORMER_LICENSE
    assert front["datasets"] == ["imagenet-1k"]  # synthetic rooms are not a Hub data set
    assert "research or evaluation purposes only" in flat(body) and "github.com/NVlabs/SegFormer" in body

    results = json.loads(results_path.read_text())
    headers = {k: h for k, h, _ in COLUMNS}
    fmts = {k: f for k, _, f in COLUMNS}
    row = metrics_row(body)
    assert list(row) == [headers[k] for k in METRIC_KEYS]
    for key in METRIC_KEYS:
        assert row[headers[key]] == format(results["metrics"][key], fmts[key]), key
    assert f"{results['protocol']['num_images']} images" in body

    assert "network `depthnet_b0`" in body
    assert f"lr {config['optim']['lr']}" in body and f"seed {config['seed']}" in body
    assert f"{config['trainer']['max_steps']} steps, global batch {config['trainer']['batch_size']}" in body
    assert "`mit_b0.pth` (SegFormer MiT ImageNet-1k weights)" in body
    assert "saved at step 6 (epoch 1); best validation abs_rel 0.4321 at step 4" in body
    full = yaml.safe_load(body.split("```yaml\n", 1)[1].split("\n```", 1)[0])
    assert full["optim"] == config["optim"] and full["loss"] == config["loss"]
    assert "/data/weights" not in body and str(tmp_path) not in body  # local folders are not published


def test_model_card_of_a_random_init_and_of_an_unknown_recipe(tmp_path):
    scratch = recipe(tmp_path)  # quickstart: model.pretrained null
    folder = perturbed("depthnet_b0").save_pretrained(tmp_path / "a", recipe=scratch)
    front, body = card_parts(folder)
    assert front["license"] == "mit" and "license_link" not in front
    assert "random (no pretrained weights)" in body and "random initialisation" in flat(body)
    assert "No evaluation results were given" in body

    front, body = card_parts(perturbed("depthnet_b0").save_pretrained(tmp_path / "b"))
    assert front["license"] == "other" and front["license_link"] == SEGFORMER_LICENSE
    assert "Not recorded" in body and "is not recorded" in flat(body)


def test_results_of_another_network_are_refused(b0_run, tmp_path):
    _, _, _, results_path = b0_run
    other = perturbed("glpdepth_b0")
    with pytest.raises(ValueError, match=rf"{re.escape(str(results_path))}.*evaluated another network.*arch"):
        other.save_pretrained(tmp_path / "x", results=results_path)
    with pytest.raises(ValueError, match="no 'metrics' object"):
        other.save_pretrained(tmp_path / "x", results={"name": "x"})
    with pytest.raises(FileNotFoundError, match="results file not found"):
        other.save_pretrained(tmp_path / "x", results=tmp_path / "missing.json")
    assert not (tmp_path / "x").exists()  # nothing is written when the card cannot be


# ----------------------------------------------------------------------------- torch.hub
def test_torch_hub_load_from_the_repository_root(b0_run, tmp_path):
    model, ckpt, _, _ = b0_run
    hub = torch.hub.load(str(ROOT), "depthnet_b4", source="local", weights=None, trust_repo=True)
    assert type(hub) is DepthNetwork and hub.config.name == "depthnet_b4" and hub.training

    tiny = torch.hub.load(str(ROOT), "glpdepth_b0", source="local", weights=None, max_depth=5.0)
    assert tiny.config.max_depth == 5.0

    from_ckpt = torch.hub.load(str(ROOT), "depthnet_b0", source="local", weights=str(ckpt))
    assert not from_ckpt.training and not state_dicts_equal(from_ckpt.state_dict(), model.state_dict())
    folder = model.save_pretrained(tmp_path / "saved")
    from_dir = torch.hub.load(str(ROOT), "depthnet_b0", source="local", weights=str(folder))
    assert not state_dicts_equal(from_dir.state_dict(), model.state_dict())

    with pytest.raises(ValueError, match="holds a depthnet_b0 network, not depthnet_b2"):
        torch.hub.load(str(ROOT), "depthnet_b2", source="local", weights=str(folder))
    with pytest.raises(ValueError, match="only for weights=None"):
        torch.hub.load(str(ROOT), "depthnet_b0", source="local", weights=str(folder), max_depth=5.0)


def test_hubconf_has_one_entry_per_model_name():
    import importlib.util

    spec = importlib.util.spec_from_file_location("depthnet_hubconf", ROOT / "hubconf.py")
    hubconf = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hubconf)
    entries = sorted(n for n in dir(hubconf) if callable(getattr(hubconf, n)) and not n.startswith("_"))
    assert entries == sorted(list_models())
    assert "torch" in hubconf.dependencies


# ----------------------------------------------------------------------------- export
def test_export_format_pretrained_through_the_cli(b0_run, tmp_path):
    model, ckpt, _, results_path = b0_run
    out = tmp_path / "hub"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "depthnet",
            "export",
            f"ckpt_path={ckpt}",
            "format=pretrained",
            f"output={out}",
        ]
        + [f"results={results_path}"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert f"wrote {out}" in run.stdout
    loaded = from_pretrained(out)
    assert not state_dicts_equal(loaded.state_dict(), model.state_dict())
    assert metrics_row(card_parts(out)[1])  # the metrics table is there
    assert not list(tmp_path.glob("*.onnx")) and not list(tmp_path.glob("*.log"))

    refused = subprocess.run(
        [sys.executable, "-m", "depthnet", "export", f"ckpt_path={ckpt}", "format=pretrained"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert refused.returncode == 2 and "give output=DIR" in refused.stderr
    assert not (tmp_path / "model.onnx").exists()


def test_export_refuses_an_unknown_format(b0_run, tmp_path):
    _, ckpt, _, _ = b0_run
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("export", overrides=[f"ckpt_path={ckpt}", "format=tflite", f"output={tmp_path / 'x'}"])
    with pytest.raises(ValueError, match="format must be one of"):
        run_export(cfg)


# ----------------------------------------------------------------------------- refusals
@pytest.fixture
def saved(tmp_path) -> Path:
    return perturbed("depthnet_b0").save_pretrained(tmp_path / "saved")


def test_missing_folder_and_files_are_named(saved, tmp_path):
    with pytest.raises(FileNotFoundError, match="never downloads.*hf download someone/depthnet-b4"):
        from_pretrained("someone/depthnet-b4")
    with pytest.raises(FileNotFoundError, match="no such folder"):
        from_pretrained(tmp_path / "nowhere")
    ckpt = tmp_path / "b0.pt"
    save_checkpoint(ckpt, model_checkpoint(perturbed("depthnet_b0")))
    assert from_pretrained(ckpt).config.name == "depthnet_b0"  # a checkpoint file or a folder
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        from_pretrained(tmp_path / "missing.pt")

    (saved / WEIGHTS_NAME).rename(saved / "pytorch_model.bin")
    with pytest.raises(
        FileNotFoundError, match=rf"{re.escape(str(saved / WEIGHTS_NAME))} not found \(pytorch_model.bin"
    ):
        from_pretrained(saved)
    (saved / CONFIG_NAME).unlink()
    with pytest.raises(FileNotFoundError, match=rf"{re.escape(str(saved / CONFIG_NAME))} not found"):
        from_pretrained(saved)


def test_a_folder_of_another_library_is_refused(tmp_path):
    from transformers import SegformerConfig

    folder = tmp_path / "segformer"
    SegformerConfig().save_pretrained(folder)
    with pytest.raises(
        ValueError,
        match=rf"{re.escape(str(folder / CONFIG_NAME))} is the config of a model of another library",
    ):
        from_pretrained(folder)
    with pytest.raises(ValueError, match="another library"):  # and it is not overwritten
        perturbed("depthnet_b0").save_pretrained(folder)
    assert not (folder / WEIGHTS_NAME).exists()

    timm_like = tmp_path / "timm"
    timm_like.mkdir()
    (timm_like / CONFIG_NAME).write_text(json.dumps({"architecture": "resnet50", "num_classes": 1000}))
    with pytest.raises(ValueError, match="another library"):
        from_pretrained(timm_like)
    (timm_like / CONFIG_NAME).write_text(json.dumps({"encoder": "mit_b0", "num_classes": 1000}))
    with pytest.raises(ValueError, match=r"not a depthnet model config.*num_classes"):
        from_pretrained(timm_like)
    (timm_like / CONFIG_NAME).write_text("{not json")
    with pytest.raises(
        ValueError, match=rf"{re.escape(str(timm_like / CONFIG_NAME))}: not a valid JSON file"
    ):
        from_pretrained(timm_like)


def test_mismatched_or_broken_weights_are_refused(saved):
    config = json.loads((saved / CONFIG_NAME).read_text())
    (saved / CONFIG_NAME).write_text(json.dumps({**config, "decoder_channels": 32}))
    with pytest.raises(
        ValueError, match=rf"(?s){re.escape(str(saved / WEIGHTS_NAME))} does not match.*shape mismatches"
    ):
        from_pretrained(saved)
    (saved / CONFIG_NAME).write_text(json.dumps({**config, "encoder": "mit_b1"}))
    with pytest.raises(
        ValueError,
        match=rf"(?s){re.escape(str(saved / WEIGHTS_NAME))} does not match.*{re.escape(str(saved / CONFIG_NAME))}",
    ):
        from_pretrained(saved)
    (saved / CONFIG_NAME).write_text(json.dumps(config))
    data = (saved / WEIGHTS_NAME).read_bytes()
    (saved / WEIGHTS_NAME).write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=rf"{re.escape(str(saved / WEIGHTS_NAME))}: cannot read the weights"):
        from_pretrained(saved)


def test_non_finite_weights_are_not_saved(tmp_path):
    model = perturbed("depthnet_b0")
    with torch.no_grad():
        next(model.decoder.parameters()).view(-1)[0] = float("nan")
    with pytest.raises(ValueError, match="NaN or inf"):
        model.save_pretrained(tmp_path / "x")
    assert not (tmp_path / "x").exists()
