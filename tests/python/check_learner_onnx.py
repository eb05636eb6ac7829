#!/usr/bin/env python3
"""Independent check of models exported by dynav-learner (Rust, onnx-protobuf):

    check_learner_onnx.py CASES_JSON

CASES_JSON: {"models": [{"file", "preset", "name", "version", "a_max", "runs": [{"n", "obstacle_map",
"state", "command", "accel_mean", "log_std", "value"}]}]} where the outputs are what the learner's
burn forward pass computed on those inputs. For each model: `onnx.checker.check_model(full_check=True)`,
the contract's signature (symbolic batch axis), opset/IR version and metadata (the obs-spec hash
recomputed here), then Python onnxruntime on the same inputs against the Rust outputs. Prints a JSON
report {"models": [{"file", "checker", "diffs": [{"n", "accel_mean", "log_std", "value"}]}], "errors": []}.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort

sys.path.insert(0, str(Path(__file__).parent))
from make_policy_models import fnv1a_hex  # noqa: E402  (the tests' one Python FNV-1a)


def dims(vi) -> list:
    return [d.dim_param if d.HasField("dim_param") else d.dim_value for d in vi.type.tensor_type.shape.dim]


def main() -> int:
    spec = json.loads(open(sys.argv[1]).read())
    report = {"models": [], "errors": []}
    for m in spec["models"]:
        err = lambda msg: report["errors"].append(f"{m['file']}: {msg}")
        model = onnx.load(m["file"])
        try:
            onnx.checker.check_model(model, full_check=True)
            checker = "ok"
        except Exception as e:  # noqa: BLE001 - the report says what failed
            checker = f"failed: {e}"
            err(checker)
        if model.ir_version != 8 or [(o.domain, o.version) for o in model.opset_import] != [("", 17)]:
            err(f"ir {model.ir_version} opsets {model.opset_import}")
        g = model.graph
        ins = {vi.name: dims(vi) for vi in g.input}
        outs = {vi.name: dims(vi) for vi in g.output}
        if ins != {"obstacle_map": ["N", 1, 36, 36], "state": ["N", 4], "command": ["N", 2]}:
            err(f"inputs {ins}")
        if outs != {"accel_mean": ["N", 2], "log_std": [2], "value": ["N", 1]}:
            err(f"outputs {outs}")
        for vi in list(g.input) + list(g.output):
            if vi.type.tensor_type.elem_type != onnx.TensorProto.FLOAT:
                err(f"{vi.name} is not float32")
        meta = {p.key: p.value for p in model.metadata_props}
        want = {"dynav.name": m["name"], "dynav.version": str(m["version"]), "dynav.preset": m["preset"]}
        for k, v in want.items():
            if meta.get(k) != v:
                err(f"{k} = {meta.get(k)!r}, expected {v!r}")
        if abs(float(meta.get("dynav.a_max", "nan")) - m["a_max"]) > 1e-6:
            err(f"dynav.a_max = {meta.get('dynav.a_max')!r}")
        if fnv1a_hex(meta.get("dynav.obs_spec", "")) != meta.get("dynav.obs_spec_hash"):
            err("dynav.obs_spec_hash does not match dynav.obs_spec")
        sess = ort.InferenceSession(m["file"], providers=["CPUExecutionProvider"])
        diffs = []
        for r in m["runs"]:
            n = r["n"]
            feeds = {
                "obstacle_map": np.asarray(r["obstacle_map"], dtype=np.float32).reshape(n, 1, 36, 36),
                "state": np.asarray(r["state"], dtype=np.float32).reshape(n, 4),
                "command": np.asarray(r["command"], dtype=np.float32).reshape(n, 2),
            }
            mean, log_std, value = sess.run(["accel_mean", "log_std", "value"], feeds)
            if mean.shape != (n, 2) or log_std.shape != (2,) or value.shape != (n, 1):
                err(f"n={n}: output shapes {mean.shape} {log_std.shape} {value.shape}")
                continue
            d = lambda a, b: float(np.max(np.abs(a.reshape(-1) - np.asarray(b, dtype=np.float32))))
            diffs.append({
                "n": n,
                "accel_mean": d(mean, r["accel_mean"]),
                "log_std": d(log_std, r["log_std"]),
                "value": d(value, r["value"]),
            })
        report["models"].append({"file": m["file"], "checker": checker, "diffs": diffs})
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
