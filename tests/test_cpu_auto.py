"""The CPU's features and the ``auto`` choice, with the CPU's reports faked: the three CPU classes
of docs/benchmarks.md (AMX Xeon, AVX-512 with BF16, AVX2 only) and aarch64, each as py-cpuinfo
and OpenVINO report it; the int8 variant records; the emulated-precision warning; ``depthnet
info`` on this machine without torch."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from depthnet.runtime import auto, cpu
from depthnet.runtime.cpu import choose, from_reports

ROOT = Path(__file__).resolve().parents[1]
ALL = {"onnxruntime", "openvino", "torch"}


def report(flags, name="CPU", hz=2.45e9, arch="x86_64"):
    return {
        "flags": list(flags),
        "brand_raw": name,
        "hz_advertised": [hz, 0],
        "arch_string_raw": arch,
        "count": 2,
    }


BASE = ["fpu", "sse4_2", "avx", "avx2", "fma", "f16c"]
AVX512 = BASE + ["avx512f", "avx512bw", "avx512vl", "avx512dq"]
# the machines of the issue and the docs, as py-cpuinfo spells their flags
XEON_AMX = report(
    AVX512 + ["avx512_vnni", "avx512vnni", "avx512_bf16", "avx512_fp16", "amx_bf16", "amx_int8", "amx_tile"],
    "Intel(R) Xeon(R) Processor",
)
ZEN5 = report(AVX512 + ["avx512_vnni", "avx512vnni", "avx512_bf16", "avx_vnni"], "AMD EPYC", 2.6e9)
ZEN2 = report(BASE, "AMD EPYC 7B12")
GRAVITON3 = report(["fp", "asimd", "asimddp", "sve", "bf16", "i8mm"], "Neoverse-V1", 2.6e9, "aarch64")


def features(rep, caps=("FP32", "INT8", "BIN"), cores=2):
    return from_reports(rep, caps, None, cores=cores, logical=cores)


def test_each_cpu_class_is_named_with_its_native_features():
    amx = features(XEON_AMX, ("BF16", "FP32", "INT8", "FP16"))
    zen5 = features(ZEN5, ("BF16", "FP32", "INT8"))
    avx2 = features(ZEN2)
    arm = features(GRAVITON3)
    assert (amx.cpu_class, amx.native_bf16, amx.int8_dot) == ("amx", "AMX-BF16", "AMX-INT8")
    assert (zen5.cpu_class, zen5.native_bf16, zen5.int8_dot) == ("avx512_bf16", "AVX512-BF16", "AVX512-VNNI")
    assert (avx2.cpu_class, avx2.native_bf16, avx2.int8_dot, avx2.vector) == ("avx2", None, None, "AVX2")
    assert (arm.cpu_class, arm.native_bf16, arm.int8_dot, arm.vector) == (
        "arm",
        "ARM BF16",
        "ARM I8MM",
        "SVE",
    )
    # the float precision auto runs: bf16 only where the CPU has it natively
    assert [f.float_precision for f in (amx, zen5, avx2, arm)] == ["bf16", "bf16", "fp32", "bf16"]
    assert avx2.lacks("bf16") == "AMX-BF16 or AVX512-BF16" and zen5.lacks("bf16") is None
    assert avx2.lacks("fp32") is None and avx2.lacks("int8") is None  # int8 runs, only without dot products
    # AVX-512 without BF16 (Skylake-SP): its own class, bf16 emulated
    skx = features(report(AVX512 + ["avx512_vnni"]))
    assert skx.cpu_class == "avx512" and skx.emulated("bf16") and skx.int8_dot == "AVX512-VNNI"
    assert amx.sources == ("py-cpuinfo", "openvino")


def test_openvino_report_decides_bf16_only_without_flags():
    no_flags = from_reports(None, ("BF16", "FP32"), None, cores=2, logical=2)
    assert no_flags.native_bf16 == "BF16 (OpenVINO's report)" and no_flags.sources == ("openvino",)
    # with py-cpuinfo's flags, an AVX2 CPU is AVX2 whatever an old plugin claims
    assert features(ZEN2, ("BF16", "FP32")).native_bf16 is None


def test_physical_peak_from_lanes_fma_units_cores_and_clock():
    avx2 = features(ZEN2)  # the 2 cores x 2 FMA x 8 fp32 lanes x 2.45 GHz = 157 GFLOP/s
    assert avx2.peak_flops("fp32") == pytest.approx(2 * 2 * 2 * 8 * 2.45e9)
    assert avx2.peak_flops("bf16") is None and avx2.peak_flops("int8") == pytest.approx(2 * avx2.peak_flops())
    zen5 = features(ZEN5)
    assert zen5.peak_flops("fp32") == pytest.approx(2 * 2 * 2 * 16 * 2.6e9)
    assert zen5.peak_flops("bf16") == pytest.approx(2 * zen5.peak_flops()) and zen5.peak_flops(
        "int8"
    ) == pytest.approx(4 * zen5.peak_flops())
    assert features(XEON_AMX).peak_flops("bf16") > 10 * features(XEON_AMX).peak_flops()
    assert from_reports({"flags": ["avx2"]}, None, cores=1, logical=1).peak_flops() is None  # no clock
    rec = zen5.to_dict()
    assert rec["cpu_class"] == "avx512_bf16" and rec["peak_gflops"]["fp32"] == pytest.approx(332.8)
    json.dumps(rec)


@pytest.mark.parametrize(
    "rep, kind, int8, expected",
    [
        (ZEN2, "onnx", (), ("openvino", "fp32")),  # AVX2: OpenVINO f32 fastest (1401 vs ORT 1505 ms)
        (ZEN2, "checkpoint", (), ("torch", "fp32")),  # never the emulated bf16 (9x slower)
        (ZEN2, "onnx", {"openvino"}, ("openvino", "int8")),
        (ZEN2, "onnx", {"onnxruntime"}, ("onnxruntime", "int8")),
        (ZEN5, "onnx", (), ("openvino", "bf16")),
        (ZEN5, "checkpoint", (), ("torch", "bf16")),  # 70 vs 110 ms on depthnet_b0
        (ZEN5, "onnx", {"openvino"}, ("openvino", "int8")),  # NNCF int8 174 vs bf16 233 ms
        (XEON_AMX, "onnx", {"openvino"}, ("openvino", "bf16")),  # AMX: bf16 as fast as int8
        (XEON_AMX, "openvino_ir", (), ("openvino", "bf16")),
        (GRAVITON3, "checkpoint", (), ("torch", "bf16")),
    ],
)
def test_choose_per_cpu_class(rep, kind, int8, expected):
    c = choose(features(rep), ALL, kind, int8)
    assert (c.backend, c.precision) == expected
    assert features(rep).class_label in c.reason


def test_choose_among_installed_runtimes_only():
    c = choose(features(ZEN5), {"onnxruntime"}, "onnx")
    assert (c.backend, c.precision) == ("onnxruntime", "fp32") and "not installed" in c.reason
    c = choose(features(ZEN2), {"onnxruntime"}, "onnx", {"openvino"})  # the NNCF IR needs openvino
    assert (c.backend, c.precision) == ("onnxruntime", "fp32")
    with pytest.raises(ValueError, match="model kind"):
        choose(features(ZEN2), ALL, "tflite")


def _fake_onnx(tmp_path) -> Path:
    path = tmp_path / "m.onnx"
    path.write_bytes(b"not read by resolve")
    return path


def test_resolve_counts_an_int8_variant_only_with_its_measured_error(tmp_path):
    onnx = _fake_onnx(tmp_path)
    f = features(ZEN2)
    assert auto.resolve(onnx, features=f, installed=ALL).precision == "fp32"
    xml = auto.variant_path(onnx, "openvino")
    xml.write_text("<net/>")
    assert xml.name == "m.int8_nncf.xml"
    assert auto.resolve(onnx, features=f, installed=ALL).precision == "fp32"  # no error record: not measured
    auto.write_error_record(xml, {"abs_rel": 0.03})
    assert auto.measured_int8(onnx) == {}  # 3 %: over the bound
    auto.write_error_record(xml, {"abs_rel": 0.004, "weights": "trained"})
    r = auto.resolve(onnx, features=f, installed=ALL)
    assert (r.backend, r.precision, r.path, r.hint) == ("openvino", "int8", xml, "fp32")
    assert "0.40 %" in r.reason and r.auto_backend and r.auto_precision
    assert "backend=openvino (auto) precision=int8 (auto)" in r.line()
    # on a CPU with native bf16 the float layers of the int8 IR run bf16
    assert auto.resolve(onnx, features=features(ZEN5), installed=ALL).hint == "bf16"
    error_file = auto.error_record_path(xml)
    error_file.write_text("{not json")
    assert auto.measured_int8(onnx) == {}
    with pytest.raises(ValueError, match="abs_rel"):
        auto.write_error_record(xml, {})


def test_resolve_runs_the_accuracy_aware_variant_where_the_plain_one_costs_too_much(tmp_path):
    """int8_nncf over 1 %, int8_nncf_acc within it: the accuracy-aware file runs; both within:
    the plain one (it quantises more layers); an unknown variant name is refused."""
    onnx = _fake_onnx(tmp_path)
    f = features(ZEN2)
    plain, acc = auto.variant_path(onnx, "openvino"), auto.variant_path(onnx, "openvino", "int8_nncf_acc")
    assert (plain.name, acc.name) == ("m.int8_nncf.xml", "m.int8_nncf_acc.xml")
    for xml in (plain, acc):
        xml.write_text("<net/>")
    auto.write_error_record(plain, {"abs_rel": 0.0147})
    r = auto.resolve(onnx, features=f, installed=ALL)
    assert r.precision == "fp32"  # acc not measured yet
    assert (
        "m.int8_nncf.xml: abs rel 1.47 % vs fp32, over 1 %" in r.reason
    )  # why the measured one does not run
    auto.write_error_record(acc, {"abs_rel": 0.0042})
    r = auto.resolve(onnx, features=f, installed=ALL)
    assert (r.backend, r.precision, r.path) == ("openvino", "int8", acc)
    assert (
        "m.int8_nncf_acc.xml: abs rel 0.42 % vs fp32; m.int8_nncf.xml: abs rel 1.47 % vs fp32, over 1 %"
        in r.reason
    )
    assert auto.measured_int8(onnx) == {"openvino": 0.0042}
    auto.write_error_record(plain, {"abs_rel": 0.006})
    assert auto.resolve(onnx, features=f, installed=ALL).path == plain
    with pytest.raises(ValueError, match="no int8 variant 'int8_fast'"):
        auto.variant_path(onnx, "openvino", "int8_fast")


def test_a_variant_measured_no_faster_than_float_on_this_cpu_class_does_not_run(tmp_path):
    """The speed in an error record counts on a CPU of the class it was timed on: there a
    variant no faster than the float path is passed over (the next variant, or float, runs and
    the reason names the file and both times); timed on another class, it still runs."""
    onnx = _fake_onnx(tmp_path)
    zen2, zen5 = features(ZEN2), features(ZEN5)
    plain, acc = auto.variant_path(onnx, "openvino"), auto.variant_path(onnx, "openvino", "int8_nncf_acc")
    static = auto.variant_path(onnx, "onnxruntime")
    for f in (plain, acc, static):
        f.write_text("x")
    slow = auto.speed_record(zen2.class_label, 90.0, 80.0, "openvino fp32")
    auto.write_error_record(plain, {"abs_rel": 0.004}, speed=slow)
    r = auto.resolve(onnx, features=zen2, installed=ALL)
    assert r.precision == "fp32" and r.backend == "openvino"
    assert (
        "m.int8_nncf.xml: measured no faster than openvino fp32 on this CPU class (90.0 vs 80.0 ms)"
        in r.reason
    )
    assert auto.resolve(onnx, features=zen5, installed=ALL).path == plain  # timed on another class
    auto.write_error_record(
        acc, {"abs_rel": 0.006, "speed": auto.speed_record(zen2.class_label, 70.0, 80.0, "x")}
    )
    assert auto.resolve(onnx, features=zen2, installed=ALL).path == acc  # the next variant, faster
    # faster, but by less than the gain int8 must show for its error (within one record's noise)
    auto.write_error_record(
        acc, {"abs_rel": 0.006, "speed": auto.speed_record(zen2.class_label, 62.6, 64.7, "openvino bf16")}
    )
    r = auto.resolve(onnx, features=zen2, installed=ALL)
    assert (
        r.precision == "fp32"
        and "m.int8_nncf_acc.xml: measured only 1.03x faster than openvino bf16" in r.reason
    )
    assert "(62.6 vs 64.7 ms; int8 runs from 1.05x)" in r.reason
    auto.write_error_record(
        acc, {"abs_rel": 0.006, "speed": auto.speed_record(zen2.class_label, 61.0, 64.7, "openvino bf16")}
    )
    assert auto.resolve(onnx, features=zen2, installed=ALL).path == acc  # 1.06x: runs
    # ONNX Runtime's static int8, measured slower than ONNX Runtime fp32: fp32 without openvino
    ort_slow = auto.speed_record(zen2.class_label, 174.0, 154.0, "onnxruntime fp32")
    auto.write_error_record(static, {"abs_rel": 0.008}, speed=ort_slow)
    r = auto.resolve(onnx, features=zen2, installed={"onnxruntime"})
    assert (r.backend, r.precision) == ("onnxruntime", "fp32") and "m.int8_static.onnx: measured" in r.reason
    auto.write_error_record(
        static, {"abs_rel": 0.008, "speed": {"cpu_class": zen2.class_label}}
    )  # unreadable
    assert auto.resolve(onnx, features=zen2, installed={"onnxruntime"}).precision == "int8"


def test_an_nncf_error_measured_with_int8_dot_products_counts_without_them_only_with_the_overflow_fix(
    tmp_path,
):
    """On an x86 CPU without int8 dot products (16-bit sums that saturate) an NNCF variant's
    error counts where it was measured there or quantised with the overflow fix on all layers;
    measured with VNNI without that fix it does not (the reason says why), while the same record
    counts on a VNNI CPU, on a record that does not say where it was measured, and for ONNX
    Runtime's static variant (its kernels measured the same on both)."""
    onnx = _fake_onnx(tmp_path)
    zen2, zen5 = features(ZEN2), features(ZEN5)
    plain, static = auto.variant_path(onnx, "openvino"), auto.variant_path(onnx, "onnxruntime")
    for f in (plain, static):
        f.write_text("x")
    vnni, here = auto.measured_on(zen5), auto.measured_on(zen2)
    assert vnni == {"cpu_class": "AVX-512 with BF16", "int8_dot": "AVX512-VNNI"} and here["int8_dot"] is None
    record = {"abs_rel": 0.006, "precision": "int8_nncf", "overflow_fix": "first_layer_only"}
    auto.write_error_record(plain, record, measured_on=vnni)
    r = auto.resolve(onnx, features=zen2, installed=ALL)
    assert r.precision == "fp32"
    assert (
        "m.int8_nncf.xml: its error was measured with AVX512-VNNI int8 dot products; this CPU has none"
        in r.reason
    )
    assert "--overflow-fix enable" in r.reason
    assert auto.resolve(onnx, features=zen5, installed=ALL).path == plain  # where it was measured: it counts
    assert auto.resolve(onnx, features=features(GRAVITON3), installed=ALL).path == plain  # not x86
    auto.write_error_record(plain, {**record, "overflow_fix": "enable"}, measured_on=vnni)
    assert auto.resolve(onnx, features=zen2, installed=ALL).path == plain
    auto.write_error_record(plain, record, measured_on=here)  # measured on a CPU like this one
    assert auto.resolve(onnx, features=zen2, installed=ALL).path == plain
    auto.write_error_record(plain, record)  # not said where: counts, as before records said it
    assert auto.resolve(onnx, features=zen2, installed=ALL).path == plain
    plain.unlink()
    auto.write_error_record(static, {"abs_rel": 0.006, "precision": "int8_static"}, measured_on=vnni)
    r = auto.resolve(onnx, features=zen2, installed={"onnxruntime"})
    assert (r.precision, r.path) == ("int8", static)


def test_a_variant_of_an_earlier_export_does_not_count(tmp_path):
    """A record names the fp32 file it was measured against: once the model is exported again (a
    retrained checkpoint), the variant left beside it does not run, and the reason says so."""
    from depthnet.runtime.contract import file_sha256

    onnx = _fake_onnx(tmp_path)
    zen2 = features(ZEN2)
    plain = auto.variant_path(onnx, "openvino")
    plain.write_text("x")
    auto.write_error_record(plain, {"abs_rel": 0.006}, model_sha256=file_sha256(onnx))
    assert auto.resolve(onnx, features=zen2, installed=ALL).path == plain
    onnx.write_bytes(b"exported again from a retrained checkpoint")
    r = auto.resolve(onnx, features=zen2, installed=ALL)
    assert (
        r.precision == "fp32"
        and "m.int8_nncf.xml: made from another m.onnx (exported again since)" in r.reason
    )


def test_resolve_with_one_of_the_two_named(tmp_path, monkeypatch):
    monkeypatch.setattr(cpu, "_WARNED", set())
    onnx = _fake_onnx(tmp_path)
    zen5 = features(ZEN5)
    r = auto.resolve(onnx, "onnxruntime", "auto", features=zen5, installed=ALL)
    assert (r.backend, r.precision, r.hint) == ("onnxruntime", "fp32", "fp32") and not r.auto_backend
    r = auto.resolve(onnx, "openvino", "auto", features=zen5, installed=ALL)
    assert (r.backend, r.precision) == ("openvino", "bf16")
    r = auto.resolve(onnx, "auto", "fp32", features=zen5, installed=ALL)
    assert (r.backend, r.precision) == ("openvino", "fp32") and r.auto_backend and not r.auto_precision
    with pytest.warns(RuntimeWarning, match="AVX512-FP16"):  # ORT's fp16 on a CPU: converted element-wise
        r = auto.resolve(onnx, "auto", "fp16", features=zen5, installed=ALL)
    assert r.backend == "onnxruntime"  # an ONNX Runtime variant
    r = auto.resolve(tmp_path / "best.pt", "auto", "auto", features=features(ZEN2), installed=ALL)
    assert (r.backend, r.precision) == ("torch", "fp32")
    r = auto.resolve(onnx, None, None, features=zen5, installed=ALL)  # None: by the file, fp32
    assert (r.backend, r.precision) == ("onnxruntime", "fp32")


def test_an_emulated_precision_warns_once_naming_the_missing_feature(tmp_path, monkeypatch):
    monkeypatch.setattr(cpu, "_WARNED", set())
    avx2 = features(ZEN2, cores=2)
    with pytest.warns(RuntimeWarning, match="no AMX-BF16 or AVX512-BF16") as record:
        auto.resolve(tmp_path / "best.pt", "auto", "bf16", features=avx2, installed=ALL, where="--precision")
    assert "precision='auto' picks fp32" in str(record[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the second time: silent
        auto.resolve(tmp_path / "best.pt", "torch", "bf16", features=avx2, installed=ALL, where="--precision")
        auto.resolve(tmp_path / "best.pt", "torch", "bf16", features=features(ZEN5), installed=ALL)  # native
        auto.resolve(tmp_path / "best.pt", "auto", "fp32", features=avx2, installed=ALL)


def test_load_warns_for_bf16_on_a_cpu_without_it(tmp_path, monkeypatch):
    """`depthnet.load` with an explicit bf16 on a faked AVX2-only CPU: the warning, then the model runs."""
    torch = pytest.importorskip("torch")
    import depthnet
    from depthnet.checkpoint import model_checkpoint, save_checkpoint
    from depthnet.models import build_model

    torch.manual_seed(0)
    net = build_model("depthnet_b0", decoder_channels=16).eval()
    ckpt = tmp_path / "best.pt"
    save_checkpoint(ckpt, model_checkpoint(net))
    monkeypatch.setattr(cpu, "_WARNED", set())
    monkeypatch.setattr(auto, "detect", lambda: features(ZEN2))
    monkeypatch.setattr(cpu, "detect", lambda *a: features(ZEN2))
    with pytest.warns(RuntimeWarning, match="AVX512-BF16"):
        est = depthnet.load(ckpt, precision="bf16")
    assert "bf16" in est.providers[0]
    est = depthnet.load(ckpt)  # auto on the faked AVX2 CPU: fp32 on PyTorch
    assert est.choice.precision == "fp32" and est.choice.backend == "torch" and "fp32" in est.providers[0]
    monkeypatch.setattr(auto, "detect", lambda: features(ZEN5))
    assert depthnet.load(ckpt).choice.precision == "bf16"


def test_depthnet_info_runs_without_torch():
    code = (
        "import sys, json, depthnet.cli\n"
        "rc = depthnet.cli.main(['info', '--json'])\n"
        "print(json.dumps({'rc': rc, 'torch': 'torch' in sys.modules}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120, check=True
    ).stdout
    rec = json.loads(out[: out.rindex("}\n{") + 2]) if "}\n{" in out else None
    tail = json.loads(out.strip().splitlines()[-1])
    assert tail == {"rc": 0, "torch": False}
    assert rec is not None and rec["cpu"]["cpu_class"] in cpu.CPU_CLASSES
    assert set(rec["auto"]) == set(cpu.MODEL_KINDS) and rec["versions"]["onnxruntime"]
    text = subprocess.run(
        [sys.executable, "-m", "depthnet", "info"], capture_output=True, text=True, cwd=ROOT, timeout=120
    ).stdout
    assert "class " in text and "model.onnx  ->" in text and "versions" in text
