"""The actor of a learned policy as an ONNX model, its observation normalisation folded in.

Input ``observation`` (N, obs_size) float32: the policy's observation, i.e. the env's
observation (:mod:`quad_gym.envs.layout`) with the policy's extra entries appended
(:mod:`train.obs_integral`); output ``action`` (N, 4) float32 in [-1, 1], the deterministic
action before the env's low-pass and action map. Graph: (obs - mean) * 1/sqrt(var + eps),
clip, then per layer MatMul, Add, activation, then clip to [-1, 1]. Needs the ``export``
extra (``onnx``); the bytes are deterministic.
"""

from __future__ import annotations

import numpy as np

__all__ = ["onnx_bytes", "OPSET", "IR_VERSION"]

OPSET = 17
IR_VERSION = 8  # read by every onnxruntime since 1.10
_ACT_OPS = {1: "Tanh", 2: "Relu", 3: "Elu", 4: "LeakyRelu", 5: "Sigmoid"}


def onnx_bytes(spec: dict, title: str) -> bytes:
    """The serialised model of the actor arrays ``spec`` (:meth:`train.policy.LearnedPolicy.actor_spec`)."""
    import onnx  # onnx (the export extra): only for --format onnx
    from onnx import TensorProto, helper, numpy_helper  # onnx (the export extra)

    nodes, inits = [], []

    def const(name, value):
        inits.append(numpy_helper.from_array(np.asarray(value, dtype=np.float32), name))
        return name

    d = int(spec["obs_size"])
    clip = float(spec["clip_obs"]) if np.isfinite(spec["clip_obs"]) else float(np.finfo(np.float32).max)
    nodes.append(helper.make_node("Sub", ["observation", const("obs_mean", spec["obs_mean"])], ["centred"]))
    nodes.append(helper.make_node("Mul", ["centred", const("obs_inv_scale", 1.0 / np.asarray(spec["obs_scale"]))],
                                  ["scaled"]))
    nodes.append(helper.make_node("Clip", ["scaled", const("clip_lo", -clip), const("clip_hi", clip)], ["x0"]))
    x = "x0"
    for i, (off, n_in, n_out, act) in enumerate(np.asarray(spec["table"], dtype=np.int64)):
        w = np.asarray(spec["params"][off:off + n_in * n_out]).reshape(n_in, n_out)
        b = np.asarray(spec["params"][off + n_in * n_out:off + n_in * n_out + n_out])
        nodes.append(helper.make_node("MatMul", [x, const(f"w{i}", w)], [f"m{i}"]))
        nodes.append(helper.make_node("Add", [f"m{i}", const(f"b{i}", b)], [f"z{i}"]))
        y = f"h{i}"
        if act == 0:
            nodes.append(helper.make_node("Identity", [f"z{i}"], [y]))
        elif act == 6:  # SiLU: v * sigmoid(v)
            nodes.append(helper.make_node("Sigmoid", [f"z{i}"], [f"s{i}"]))
            nodes.append(helper.make_node("Mul", [f"z{i}", f"s{i}"], [y]))
        elif act == 4:
            nodes.append(helper.make_node("LeakyRelu", [f"z{i}"], [y], alpha=0.01))
        else:
            nodes.append(helper.make_node(_ACT_OPS[int(act)], [f"z{i}"], [y]))
        x = y
    nodes.append(helper.make_node("Clip", [x, const("act_lo", -1.0), const("act_hi", 1.0)], ["action"]))
    graph = helper.make_graph(nodes, "actor",
                              [helper.make_tensor_value_info("observation", TensorProto.FLOAT, ["N", d])],
                              [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["N", 4])], inits)
    model = helper.make_model(graph, producer_name="quad_gym", opset_imports=[helper.make_opsetid("", OPSET)],
                              doc_string=f"quad_gym actor of {title}: observation (N, {d}) -> action (N, 4) in [-1, 1]")
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model)
    return model.SerializeToString(deterministic=True)
