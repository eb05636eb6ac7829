#!/usr/bin/env python3
"""Independent writer of dynav policy models: ONNX files built with `onnx.helper` + numpy that
meet (or, on request, break) the policy contract of services/policy/src/spec.rs.

    make_policy_models.py OUT_DIR SPEC_JSON

SPEC_JSON is a list of models: {"file", "preset": "paper"|"small", "name", "version", "a_max",
"obs_spec", "seed", "break": null|"wrong_input_name"|"bad_hash"|"fixed_batch"|"other_obs"|
"corrupt"}. The network is the paper's IMPALA-style ResNet encoder (conv3x3 -> maxpool 3x3/2 ->
residual blocks, per stack) on the 36x36 map, a dense layer, concatenation with state and
command, an MLP, a tanh mean head, a value head and a learned log-std.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

PRESETS = {
    "paper": {"channels": [16, 32, 32], "blocks": 2, "hidden": 256, "mlp": [256, 256]},
    "small": {"channels": [4, 8, 8], "blocks": 1, "hidden": 64, "mlp": [64, 64]},
}


def fnv1a_hex(text: str) -> str:
    h = 0xCBF29CE484222325
    for b in text.encode():
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return f"{h:016x}"


class Builder:
    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)
        self.nodes = []
        self.inits = []
        self.n = 0

    def name(self, p: str) -> str:
        self.n += 1
        return f"{p}_{self.n}"

    def weight(self, shape, fan_in: int) -> str:
        w = (self.rng.standard_normal(shape) * np.sqrt(2.0 / fan_in)).astype(np.float32)
        n = self.name("w")
        self.inits.append(numpy_helper.from_array(w, n))
        return n

    def bias(self, k: int) -> str:
        n = self.name("b")
        self.inits.append(numpy_helper.from_array((self.rng.standard_normal(k) * 0.01).astype(np.float32), n))
        return n

    def op(self, op: str, inputs, **attrs) -> str:
        out = self.name(op.lower())
        self.nodes.append(helper.make_node(op, inputs, [out], **attrs))
        return out

    def conv(self, x: str, cin: int, cout: int) -> str:
        return self.op("Conv", [x, self.weight((cout, cin, 3, 3), cin * 9), self.bias(cout)], pads=[1, 1, 1, 1], kernel_shape=[3, 3])

    def dense(self, x: str, fin: int, fout: int, scale: float = 1.0) -> str:
        w = self.weight((fin, fout), fin)
        if scale != 1.0:
            arr = numpy_helper.to_array(self.inits[-1]) * scale
            self.inits[-1] = numpy_helper.from_array(arr.astype(np.float32), w)
        return self.op("Gemm", [x, w, self.bias(fout)])


def build(spec: dict) -> onnx.ModelProto:
    p = PRESETS[spec["preset"]]
    b = Builder(int(spec.get("seed", 0)))
    brk = spec.get("break")
    batch = 8 if brk == "fixed_batch" else "N"
    x = "obstacle_map"
    cin, side = 1, 36
    for c in p["channels"]:
        x = b.conv(x, cin, c)
        x = b.op("MaxPool", [x], kernel_shape=[3, 3], strides=[2, 2], pads=[1, 1, 1, 1])
        side = (side + 2 - 3) // 2 + 1
        cin = c
        for _ in range(p["blocks"]):
            r = b.op("Relu", [x])
            r = b.conv(r, c, c)
            r = b.op("Relu", [r])
            r = b.conv(r, c, c)
            x = b.op("Add", [x, r])
    x = b.op("Relu", [x])
    x = b.op("Flatten", [x], axis=1)
    feat = cin * side * side
    h = b.op("Relu", [b.dense(x, feat, p["hidden"])])
    state_name = "velocity" if brk == "wrong_input_name" else "state"
    z = b.op("Concat", [h, state_name, "command"], axis=1)
    width = p["hidden"] + 6
    for k in p["mlp"]:
        z = b.op("Relu", [b.dense(z, width, k)])
        width = k
    mean_pre = b.dense(z, width, 2, scale=0.1)
    b.nodes.append(helper.make_node("Tanh", [mean_pre], ["accel_mean"]))
    v = b.dense(z, width, 1)
    b.nodes.append(helper.make_node("Identity", [v], ["value"]))
    b.inits.append(numpy_helper.from_array(np.array([-0.5, -0.7], dtype=np.float32), "log_std_param"))
    b.nodes.append(helper.make_node("Identity", ["log_std_param"], ["log_std"]))
    f = TensorProto.FLOAT
    graph = helper.make_graph(
        b.nodes,
        f"dynav-{spec['preset']}",
        [
            helper.make_tensor_value_info("obstacle_map", f, [batch, 1, 36, 36]),
            helper.make_tensor_value_info(state_name, f, [batch, 4]),
            helper.make_tensor_value_info("command", f, [batch, 2]),
        ],
        [
            helper.make_tensor_value_info("accel_mean", f, [batch, 2]),
            helper.make_tensor_value_info("log_std", f, [2]),
            helper.make_tensor_value_info("value", f, [batch, 1]),
        ],
        b.inits,
    )
    model = helper.make_model(graph, producer_name="dynav-tests/make_policy_models.py", opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    obs_spec = spec["obs_spec"] + (" other" if brk == "other_obs" else "")
    digest = "0" * 16 if brk == "bad_hash" else fnv1a_hex(obs_spec)
    meta = {
        "dynav.name": spec["name"],
        "dynav.version": str(spec["version"]),
        "dynav.preset": spec["preset"],
        "dynav.a_max": str(spec.get("a_max", 6.0)),
        "dynav.obs_spec": obs_spec,
        "dynav.obs_spec_hash": digest,
    }
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model, full_check=True)
    return model


def main() -> int:
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    specs = json.loads(Path(sys.argv[2]).read_text())
    for spec in specs:
        path = out / spec["file"]
        if spec.get("break") == "corrupt":
            path.write_bytes(b"\x08\x07this is not an ONNX model" * 10)
            continue
        onnx.save(build(spec), str(path))
    return 0


if __name__ == "__main__":
    sys.exit(main())
