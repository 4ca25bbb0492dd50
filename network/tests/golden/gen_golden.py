#!/usr/bin/env python3
"""Golden fixtures for the Deep Tracking forward step, computed independently
of the Rust code (NumPy only, float64, its own convolution via sliding
windows and einsum — not a port of the Rust kernels).

The network (DESIGN.md, "The network"):
    e   = sigmoid(conv7x7(x_t, 2->8, pad 3))
    b_t = sigmoid(conv5x5(concat[e, b_{t-1}], 24->16, pad 2))
    p_t = sigmoid(conv7x7(b_t, 16->1, pad 3))
cross-correlation with zero padding, as PyTorch's conv2d, weights [out, in, kh, kw].

Writes beside this script, for a 12x9 grid (height x width) and 3 steps:
    <tensor>.bin   raw little-endian float32, C order
    manifest.txt   one line per tensor: "<name> <file> <dim0> <dim1> ..."
Parameters use the weight-file names (encoder.weight, ..., initial_belief);
inputs are `observations` [3, 2, 12, 9]; expected outputs `encoded`
[3, 8, 12, 9], `belief` [3, 16, 12, 9] and `occupancy` [3, 12, 9], computed
in float64 and rounded to float32 once at the end.

Regenerate (Python 3 + NumPy; `pip install numpy`):
    python3 network/tests/golden/gen_golden.py
The output is deterministic for a given NumPy version (seeded Generator, PCG64).
"""

import os

import numpy as np

HEIGHT, WIDTH, STEPS, SEED = 12, 9, 3, 20160212
HERE = os.path.dirname(os.path.abspath(__file__))


def conv2d_same(x, w, b):
    """x [C, H, W], w [O, C, k, k], b [O] -> [O, H, W], stride 1, zero pad k//2."""
    k = w.shape[2]
    p = k // 2
    xp = np.pad(x, ((0, 0), (p, p), (p, p)))
    windows = np.lib.stride_tricks.sliding_window_view(xp, (k, k), axis=(1, 2))  # [C, H, W, k, k]
    return np.einsum("chwij,ocij->ohw", windows, w) + b[:, None, None]


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def uniform(rng, shape, fan_in):
    bound = 1.0 / np.sqrt(fan_in)
    return rng.uniform(-bound, bound, size=shape)


def main():
    rng = np.random.default_rng(SEED)
    # Weights four times PyTorch's default scale, so the pre-activations leave the
    # sigmoid's linear region.
    params = {
        "encoder.weight": 4 * uniform(rng, (8, 2, 7, 7), 2 * 49),
        "encoder.bias": 4 * uniform(rng, (8,), 2 * 49),
        "tracker.weight": 4 * uniform(rng, (16, 24, 5, 5), 24 * 25),
        "tracker.bias": 4 * uniform(rng, (16,), 24 * 25),
        "decoder.weight": 4 * uniform(rng, (1, 16, 7, 7), 16 * 49),
        "decoder.bias": 4 * uniform(rng, (1,), 16 * 49),
        "initial_belief": rng.uniform(0.0, 1.0, size=(16, HEIGHT, WIDTH)),
    }
    # Round the inputs to float32 first: the Rust side sees exactly these.
    params = {k: v.astype(np.float32).astype(np.float64) for k, v in params.items()}
    visible = rng.random((STEPS, HEIGHT, WIDTH)) < 0.6
    occupied = visible & (rng.random((STEPS, HEIGHT, WIDTH)) < 0.25)
    observations = np.stack([visible, occupied], axis=1).astype(np.float64)
    observations[2] = 0.0  # the last frame is blanked, as in training

    belief = params["initial_belief"]
    encoded, beliefs, occupancy = [], [], []
    for x in observations:
        e = sigmoid(conv2d_same(x, params["encoder.weight"], params["encoder.bias"]))
        belief = sigmoid(
            conv2d_same(np.concatenate([e, belief]), params["tracker.weight"], params["tracker.bias"])
        )
        p = sigmoid(conv2d_same(belief, params["decoder.weight"], params["decoder.bias"]))[0]
        encoded.append(e)
        beliefs.append(belief)
        occupancy.append(p)

    tensors = dict(params)
    tensors["observations"] = observations
    tensors["encoded"] = np.stack(encoded)
    tensors["belief"] = np.stack(beliefs)
    tensors["occupancy"] = np.stack(occupancy)
    lines = []
    for name, value in tensors.items():
        file = name.replace(".", "_") + ".bin"
        value.astype("<f4").tofile(os.path.join(HERE, file))
        lines.append(" ".join([name, file] + [str(d) for d in value.shape]))
    with open(os.path.join(HERE, "manifest.txt"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
