"""Hand-written references shared by the learner tests: a flax-layout MLP forward,
one Adam step in numpy, and a tiny random batch in the learners' batch layout."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def mlp(p, x):
    """flax Dense layers: x @ kernel + bias, ReLU between."""
    layers = [p[f"Dense_{i}"] for i in range(len(p))]
    for layer in layers[:-1]:
        x = jnp.maximum(x @ layer["kernel"] + layer["bias"], 0.0)
    return x @ layers[-1]["kernel"] + layers[-1]["bias"]


def adam_step(param, grad, t=1, lr=1e-3, b1=0.9, b2=0.999, eps=1e-8):
    """Adam's step t from zero moments, written out."""
    m = (1 - b1) * grad
    v = (1 - b2) * grad**2
    return param - lr * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps)


def adam_tree(params, grads, lr=1e-3):
    return jax.tree.map(lambda p, g: adam_step(np.asarray(p), np.asarray(g), lr=lr), params, grads)


def batch(obs_size: int, action_size: int, seed: int = 0, n: int = 64) -> dict:
    """Random normalised inputs, actions in [-1, 1], sparse -1/0 rewards, PER-like weights."""
    rng = np.random.default_rng(seed)
    return {
        "obs": jnp.asarray(rng.normal(size=(n, obs_size)), jnp.float32),
        "action": jnp.asarray(rng.uniform(-1, 1, (n, action_size)), jnp.float32),
        "reward": jnp.asarray(-(rng.uniform(size=n) < 0.7).astype(np.float32)),
        "next_obs": jnp.asarray(rng.normal(size=(n, obs_size)), jnp.float32),
        "weight": jnp.asarray(rng.uniform(0.2, 1.0, n), jnp.float32),
    }


# ------------------------------------------------------------ TensorBoard event files
def _crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli), bit by bit: what TFRecord framing checksums."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def _masked(crc: int) -> int:
    return ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF


def _fields(buf: bytes):
    """(field number, wire type, value) of a protobuf message, written out."""
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = buf[i : i + 8], i + 8
        elif wire == 2:
            n, i = _varint(buf, i)
            value, i = buf[i : i + n], i + n
        elif wire == 5:
            value, i = buf[i : i + 4], i + 4
        else:
            raise ValueError(f"wire type {wire}")
        yield number, wire, value


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def read_scalars(path: str) -> list[tuple[str, int, float]]:
    """(tag, step, simple_value) of every scalar in a TensorBoard event file: TFRecord
    frames (length, masked CRC-32C, data, masked CRC-32C), checked, then the Event
    protobuf (step = field 2, summary = 5; Summary.value = 1; tag = 1, simple_value = 2)."""
    import struct

    out = []
    with open(path, "rb") as f:
        data = f.read()
    i = 0
    while i < len(data):
        header = data[i : i + 8]
        (n,) = struct.unpack("<Q", header)
        assert struct.unpack("<I", data[i + 8 : i + 12])[0] == _masked(_crc32c(header))
        event = data[i + 12 : i + 12 + n]
        assert struct.unpack("<I", data[i + 12 + n : i + 16 + n])[0] == _masked(_crc32c(event))
        i += 16 + n
        step, summaries = 0, []
        for number, _, value in _fields(event):
            if number == 2:
                step = value
            elif number == 5:
                summaries.append(value)
        for summary in summaries:
            for number, _, value in _fields(summary):
                if number != 1:
                    continue
                fields = {k: v for k, _, v in _fields(value)}
                out.append((fields[1].decode(), step, struct.unpack("<f", fields[2])[0]))
    return out
