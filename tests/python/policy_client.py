#!/usr/bin/env python3
"""Third-party client of `dynav serve`: Python eclipse-zenoh sends ActRequests (serialised by
rosbags from proto/msg) and checks the replies against Python onnxruntime on the same model files.

    policy_client.py ENDPOINT MSG_DIR CASES_JSON

CASES_JSON: {"models": {"name": "path.onnx", ...}, "a_max": 6.0, "limit": N}. Prints a JSON
report: per case the max |difference| of accel / value / log_prob, and the status codes of the
malformed requests.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import zenoh

sys.path.insert(0, str(Path(__file__).parent))
from rosbags_roundtrip import load_typestore  # noqa: E402

EPS = 1e-6


def log_prob(a, mean, log_std):
    s = np.exp(log_std)
    u = np.arctanh(np.clip(a, -1 + EPS, 1 - EPS))
    mu = np.arctanh(np.clip(mean, -1 + EPS, 1 - EPS))
    z = (u - mu) / s
    ac = np.clip(a, -1 + EPS, 1 - EPS)
    return np.sum(-0.5 * z * z - log_std - 0.5 * np.log(2 * np.pi) - np.log(1 - ac * ac + EPS), axis=-1)


def main() -> int:
    endpoint, msg_dir, cases = sys.argv[1], Path(sys.argv[2]), json.loads(Path(sys.argv[3]).read_text())
    store = load_typestore(msg_dir)
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    ActRequest = store.types["dynav_msgs/msg/ActRequest"]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    rng = np.random.default_rng(11)
    report = {"cases": [], "errors": [], "status": {}}

    def ask(key: str, payload: bytes):
        for reply in session.get(key, payload=payload, timeout=5.0):
            if reply.ok is None:
                report["errors"].append(f"{key}: error reply {reply.err.payload.to_bytes()!r}")
                return None
            return store.deserialize_cdr(reply.ok.payload.to_bytes(), "dynav_msgs/msg/ActReply")
        report["errors"].append(f"{key}: no reply")
        return None

    def request(name, maps, states, cmds, mode=0, seed=0, policy=None):
        n = maps.shape[0]
        msg = ActRequest(
            header=Header(stamp=Time(sec=1, nanosec=2), frame_id="py"),
            policy=name if policy is None else policy,
            mode=mode,
            seed=seed,
            batch=n,
            agent_ids=np.arange(n, dtype=np.uint32),
            obstacle_map=maps.reshape(-1).astype(np.float32),
            state=states.reshape(-1).astype(np.float32),
            command=cmds.reshape(-1).astype(np.float32),
        )
        return bytes(store.serialize_cdr(msg, "dynav_msgs/msg/ActRequest"))

    # Wait until the server answers (the peers may take a moment to connect).
    first = next(iter(cases["models"]))
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        replies = list(session.get(f"dynav/policy/{first}/info", timeout=1.0))
        if replies and replies[0].ok is not None:
            break
        time.sleep(0.1)

    for name, path in cases["models"].items():
        sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
        for n, mode in [(1, 0), (5, 0), (3, 1)]:
            maps = rng.uniform(0, 1, (n, 1, 36, 36)).astype(np.float32)
            states = rng.normal(0, 2, (n, 4)).astype(np.float32)
            cmds = rng.normal(0, 6, (n, 2)).astype(np.float32)
            rep = ask(f"dynav/policy/{name}/act", request(name, maps, states, cmds, mode=mode, seed=99))
            if rep is None:
                continue
            mean, log_std, value = sess.run(["accel_mean", "log_std", "value"], {"obstacle_map": maps, "state": states, "command": cmds})
            accel = np.asarray(rep.accel, dtype=np.float64).reshape(n, 2)
            a = accel / cases["a_max"]
            case = {"policy": name, "n": n, "mode": mode, "status": int(rep.status), "error": rep.error, "version": int(rep.policy_version)}
            if rep.status == 0:
                case["value_diff"] = float(np.max(np.abs(np.asarray(rep.value) - value.reshape(-1))))
                case["log_prob_diff"] = float(np.max(np.abs(np.asarray(rep.log_prob) - log_prob(a, mean, log_std))))
                if mode == 0:
                    case["accel_diff"] = float(np.max(np.abs(accel - mean * cases["a_max"])))
                else:
                    # Sampled: inside (-a_max, a_max) and scattered around the mean.
                    case["accel_in_range"] = bool(np.all(np.abs(a) < 1.0))
                    case["accel_diff"] = 0.0
            report["cases"].append(case)

    name = first
    ok_maps = np.zeros((1, 1, 36, 36), np.float32)
    good = request(name, ok_maps, np.zeros((1, 4)), np.ones((1, 2)))
    nan_state = np.zeros((1, 4))
    nan_state[0, 2] = np.nan
    probes = {
        "garbage": b"\x00\x01\x00\x00garbage!",
        "truncated": good[: len(good) // 2],
        "nan": request(name, ok_maps, nan_state, np.ones((1, 2))),
        "oversized": request(name, np.zeros((cases["limit"] + 1, 1, 36, 36)), np.zeros((cases["limit"] + 1, 4)), np.zeros((cases["limit"] + 1, 2))),
        "wrong_policy_field": request(name, ok_maps, np.zeros((1, 4)), np.ones((1, 2)), policy="someone-else"),
    }
    for probe, payload in probes.items():
        rep = ask(f"dynav/policy/{name}/act", payload)
        report["status"][probe] = None if rep is None else [int(rep.status), rep.error]
    rep = ask("dynav/policy/ghost/act", good)
    report["status"]["unknown_policy"] = None if rep is None else [int(rep.status), rep.error]
    # The server still serves after all that.
    rep = ask(f"dynav/policy/{name}/act", good)
    report["status"]["after"] = None if rep is None else [int(rep.status), rep.error]
    session.close()
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
