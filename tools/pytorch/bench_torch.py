#!/usr/bin/env python3
"""The deeptrack network in PyTorch, timed beside `filter_process bench` and
`trainer_process bench` (issue 22 item 3: cost at real grid sizes).

The network is network/src/reference.rs's, layer for layer (PyTorch layout
and names, so a deeptrack weight file loads with load_state_dict):

    e_t = sigmoid(conv7x7(x_t, 2 -> 8, pad 3))             encoder
    b_t = sigmoid(conv5x5(cat[e_t, b_{t-1}], 24 -> 16, pad 2))  tracker
    p_t = sigmoid(conv7x7(b_t, 16 -> 1, pad 3))            decoder

x_t is the observation {visible, occupied}; b_0 the learned initial belief
[16, H, W]. Two things are timed, on one thread:

* the filter step: one forward step, batch 1, the belief carried from the
  step before (what the deployed filter runs per scan; deeptrack's bench
  also decodes the scan into x_t, which this side skips);
* the training iteration: batch 2 sequences of 100 steps, the official
  10-shown/10-blanked input dropout, the unsupervised loss (BCE against the
  un-dropped occupied plane weighted by the un-dropped visible plane, summed
  over cells and steps and divided by T*H*W), back-propagation through time,
  one optimiser step.

Each is timed in every variant that runs here (eager, no_grad vs
inference_mode, channels_last, torch.jit.trace / torch.jit.script,
torch.compile when a C++ compiler is there); a variant that fails is
reported with its error, not silently dropped. The output is one JSON
object (--json) or a table; "best" names the fastest variant per size.
"""

import argparse
import json
import math
import os
import sys
import time
import warnings

import torch
import torch.nn as nn
import torch.nn.functional as F


class DeepTracking(nn.Module):
    """The 3-convolution recurrent filter, PyTorch's default initialisation."""

    def __init__(self, height: int, width: int):
        super().__init__()
        self.encoder = nn.Conv2d(2, 8, 7, padding=3)
        self.tracker = nn.Conv2d(24, 16, 5, padding=2)
        self.decoder = nn.Conv2d(16, 1, 7, padding=3)
        self.initial_belief = nn.Parameter(torch.zeros(16, height, width))

    def forward(self, x: torch.Tensor, belief: torch.Tensor):
        """One step: (x_t, b_{t-1}) -> (decoder logits z_t, b_t); p_t = sigmoid(z_t)."""
        e = torch.sigmoid(self.encoder(x))
        b = torch.sigmoid(self.tracker(torch.cat([e, belief], 1)))
        return self.decoder(b), b


def observations(steps: int, batch: int, h: int, w: int, gen: torch.Generator):
    """Random binary observations as trainer_process bench draws them: each
    cell visible with probability 0.6 and, if visible, occupied with 0.1.
    The cost does not depend on the content."""
    visible = (torch.rand(steps, batch, 1, h, w, generator=gen) < 0.6).float()
    occupied = visible * (torch.rand(steps, batch, 1, h, w, generator=gen) < 0.1).float()
    return torch.cat([visible, occupied], 2)


def percentile(sorted_us, q):
    """The q-quantile (0..1) of sorted samples, nearest rank."""
    i = min(len(sorted_us) - 1, max(0, math.ceil(q * len(sorted_us)) - 1))
    return sorted_us[i]


def median(values):
    s = sorted(values)
    n = len(s)
    return s[n // 2] if n % 2 else (s[n // 2 - 1] + s[n // 2]) / 2


# ---------------------------------------------------------------- filter step

STEP_VARIANTS = [
    "eager",
    "inference_mode",
    "channels_last",
    "jit_trace",
    "jit_script",
    "compile",
    "compile_channels_last",
]


def step_function(variant: str, net: DeepTracking, x0: torch.Tensor, b0: torch.Tensor):
    """The step callable of `variant`, the context it runs under, and the
    memory format its inputs take."""
    fmt = torch.contiguous_format
    ctx = torch.inference_mode
    fn = net
    if variant == "eager":
        ctx = torch.no_grad
    elif variant == "inference_mode":
        pass
    elif variant == "channels_last":
        fmt = torch.channels_last
        net = net.to(memory_format=fmt)
        fn = net
    elif variant in ("jit_trace", "jit_script"):
        net.eval()
        with torch.no_grad():
            m = torch.jit.trace(net, (x0, b0)) if variant == "jit_trace" else torch.jit.script(net)
            fn = torch.jit.optimize_for_inference(torch.jit.freeze(m))
        ctx = torch.no_grad
    elif variant in ("compile", "compile_channels_last"):
        if variant == "compile_channels_last":
            fmt = torch.channels_last
            net = net.to(memory_format=fmt)
        fn = torch.compile(net, mode="max-autotune-no-cudagraphs", dynamic=False)
    else:
        raise ValueError(variant)
    return fn, ctx, fmt


def time_step(variant, size, steps, warmup, seed):
    torch.manual_seed(seed)
    net = DeepTracking(size, size)
    gen = torch.Generator().manual_seed(seed)
    xs = observations(64, 1, size, size, gen)
    b = net.initial_belief.detach().unsqueeze(0).clone()
    fn, ctx, fmt = step_function(variant, net, xs[0], b)
    xs = [x.contiguous(memory_format=fmt) for x in xs]
    b = b.contiguous(memory_format=fmt)
    samples = []
    with ctx():
        for i in range(warmup + steps):
            x = xs[i % len(xs)]
            t0 = time.perf_counter_ns()
            z, b = fn(x, b)
            torch.sigmoid(z)
            t1 = time.perf_counter_ns()
            if i >= warmup:
                samples.append((t1 - t0) / 1e3)
    samples.sort()
    return {
        "p50_us": percentile(samples, 0.5),
        "p99_us": percentile(samples, 0.99),
        "p999_us": percentile(samples, 0.999),
        "max_us": samples[-1],
        "mean_us": sum(samples) / len(samples),
        "steps": steps,
    }


# --------------------------------------------------------- training iteration

TRAIN_VARIANTS = ["eager", "channels_last", "jit_trace", "compile", "compile_channels_last"]


def time_training(variant, size, batch, seq_len, iterations, seed, optimizer):
    torch.manual_seed(seed)
    net = DeepTracking(size, size)
    gen = torch.Generator().manual_seed(seed)
    xs = observations(seq_len, batch, size, size, gen)
    last = variant in ("channels_last", "compile_channels_last")
    fmt = torch.channels_last if last else torch.contiguous_format
    if last:
        net = net.to(memory_format=fmt)
    step = net
    if variant == "jit_trace":
        b = net.initial_belief.detach().unsqueeze(0).expand(batch, -1, -1, -1).contiguous()
        step = torch.jit.trace(net, (xs[0], b))
    elif variant in ("compile", "compile_channels_last"):
        step = torch.compile(net, dynamic=False)
    # The official dropout: frames 10..19, 30..39, ... are blanked inputs;
    # the loss still compares with the un-dropped observation.
    shown = torch.tensor([(t // 10) % 2 == 0 for t in range(seq_len)], dtype=torch.float32)
    inputs = [(xs[t] * shown[t]).contiguous(memory_format=fmt) for t in range(seq_len)]
    targets = [xs[t][:, 1:2] for t in range(seq_len)]
    weights = [xs[t][:, 0:1] for t in range(seq_len)]
    if optimizer == "adam":
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    else:
        opt = torch.optim.Adagrad(net.parameters(), lr=0.01)
    norm = seq_len * size * size * batch

    def iteration():
        opt.zero_grad(set_to_none=True)
        b = net.initial_belief.unsqueeze(0).expand(batch, -1, -1, -1).contiguous(memory_format=fmt)
        loss = 0.0
        for t in range(seq_len):
            z, b = step(inputs[t], b)
            loss = loss + F.binary_cross_entropy_with_logits(
                z, targets[t], weight=weights[t], reduction="sum"
            )
        loss = loss / norm
        loss.backward()
        opt.step()
        return loss.item()

    iteration()
    iteration()
    wall = []
    for _ in range(iterations):
        t0 = time.perf_counter()
        iteration()
        wall.append((time.perf_counter() - t0) * 1e3)
    m = median(wall)
    return {
        "iteration_ms_median": m,
        "iteration_ms_min": min(wall),
        "iterations_per_s": 1e3 / m,
        "iterations": iterations,
        "batch": batch,
        "seq_len": seq_len,
        "optimizer": optimizer,
    }


def check_golden(folder: str) -> float:
    """Runs the module on network/tests/golden (the NumPy fixtures every Rust
    kernel is tested against) and returns the largest deviation of its
    occupancy and belief from theirs; exits if it is not the same network."""
    tensors = {}
    with open(f"{folder}/manifest.txt") as manifest:
        for line in manifest:
            name, file, *dims = line.split()
            raw = open(f"{folder}/{file}", "rb").read()
            t = torch.frombuffer(bytearray(raw), dtype=torch.float32)
            tensors[name] = t.reshape([int(d) for d in dims])
    h, w = tensors["initial_belief"].shape[1:]
    net = DeepTracking(h, w)
    net.load_state_dict({k: v for k, v in tensors.items() if k in net.state_dict()}, strict=True)
    worst = 0.0
    with torch.no_grad():
        b = net.initial_belief.unsqueeze(0)
        for t, x in enumerate(tensors["observations"]):
            z, b = net(x.unsqueeze(0), b)
            worst = max(
                worst,
                (torch.sigmoid(z)[0, 0] - tensors["occupancy"][t]).abs().max().item(),
                (b[0] - tensors["belief"][t]).abs().max().item(),
            )
    if not worst < 1e-5:
        sys.exit(f"bench_torch.py: the module is not deeptrack's network: {worst} off the golden fixtures")
    return worst


def run_variant(fn, *args):
    try:
        return fn(*args)
    except Exception as e:  # a variant that does not run here is reported, not fatal
        return {"error": f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"[:300]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="50,100,128", help="square grid sides, comma-separated")
    ap.add_argument("--steps", type=int, default=1000, help="timed filter steps (>= 500)")
    ap.add_argument("--warmup", type=int, default=100, help="untimed filter steps first")
    ap.add_argument("--iterations", type=int, default=10, help="timed training iterations (after 2)")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--seq-len", type=int, default=100)
    ap.add_argument("--optimizer", choices=["adam", "adagrad"], default="adam")
    ap.add_argument("--step-variants", default=",".join(STEP_VARIANTS))
    ap.add_argument("--train-variants", default=",".join(TRAIN_VARIANTS))
    ap.add_argument("--no-train", action="store_true", help="time the filter step only")
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    ap.add_argument(
        "--golden",
        default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "../../network/tests/golden"),
        help="the golden fixtures checked first (the same network as reference.rs)",
    )
    a = ap.parse_args()
    if a.steps < 1 or a.iterations < 1:
        sys.exit("bench_torch.py: --steps and --iterations must be positive")
    warnings.filterwarnings("ignore", category=FutureWarning)  # torch.jit's deprecation
    torch.set_num_threads(a.threads)
    torch.set_num_interop_threads(1)
    out = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "golden_max_abs_error": check_golden(a.golden),
        "sizes": [],
    }
    for size in [int(s) for s in a.sizes.split(",")]:
        row = {"grid": f"{size}x{size}", "cells": size * size, "step": {}, "train": {}}
        for v in a.step_variants.split(","):
            row["step"][v] = run_variant(time_step, v, size, a.steps, a.warmup, a.seed)
            print(f"{size}x{size} step {v}: {row['step'][v]}", file=sys.stderr, flush=True)
        ok = {k: r for k, r in row["step"].items() if "error" not in r}
        if ok:
            row["best_step"] = min(ok, key=lambda k: ok[k]["p50_us"])
        if not a.no_train:
            for v in a.train_variants.split(","):
                row["train"][v] = run_variant(
                    time_training, v, size, a.batch, a.seq_len, a.iterations, a.seed, a.optimizer
                )
                print(f"{size}x{size} train {v}: {row['train'][v]}", file=sys.stderr, flush=True)
            ok = {k: r for k, r in row["train"].items() if "error" not in r}
            if ok:
                row["best_train"] = max(ok, key=lambda k: ok[k]["iterations_per_s"])
        out["sizes"].append(row)
    if a.json:
        print(json.dumps(out, sort_keys=True))
    else:
        for row in out["sizes"]:
            for v, r in row["step"].items():
                print(f"{row['grid']:>8} step  {v:<15} " + (r.get("error") or
                      f"p50 {r['p50_us']:.1f} us  p99.9 {r['p999_us']:.1f} us"))
            for v, r in row["train"].items():
                print(f"{row['grid']:>8} train {v:<15} " + (r.get("error") or
                      f"{r['iteration_ms_median']:.1f} ms  {r['iterations_per_s']:.3f} it/s"))


if __name__ == "__main__":
    main()
