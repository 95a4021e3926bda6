"""Multi-head cost critic vs K separate critics at K = 10, on real rollout data.

Measures, for three cost critics predicting the K = 10 discounted cost-to-go values of real
rollouts (``--source legged``, the default: this package's legged task ``envs.LeggedLocomotion``
with the paper's 10 env-measured constraints; ``--source quadruped``: dm_control's quadruped with
10 constraints built from its sensors by ``CostTransform``):

* ``multi_head``        ``MultiHeadCostValue``: one [256, 256] ELU backbone, 10 linear heads;
* ``separate``          ``SeparateCostValues``: 10 independent [256, 256] ELU networks;
* ``separate_matched``  ``SeparateCostValues`` with 10 networks of width
  ``w = matched_separate_width(...)``: as many parameters as the multi-head critic (at most);

the number of parameters (``count_parameters``), the training time per iteration and the
held-out prediction loss. Goal (issue acceptance): multi-head ≤ 0.15× the parameters and ≤ 0.5×
the time per iteration of K separate, held-out loss within 1.1×. A fourth row, ``train_mean``,
predicts every held-out row by the training targets' mean (NMSE ≈ 1): a critic must beat it to
have learnt anything.

Data, ``--source legged`` (default): ``TransformedEnv(LeggedLocomotion(num_envs=64, seed=seed),
paper_cost_transform(env))`` (Go1, flat ground, 50 Hz, 1000-step time limit); ``("next", "cost")``
holds the 10 constraints of ``paper_constraints("go1")`` (symmetry, the 11th, depends on the
policy and is not an env cost). ``--frames`` env steps (N × T, default 64 × 3000) from torchrl's
``Collector`` on the batched env (batches ``[N, t]``, concatenated along time to ``[N, T]``; the
collector resets the envs that are done). Policy: ``a = s · tanh(MLP(o)) + σ ε`` with a fixed,
randomly initialised tanh MLP of ``observation`` (state feedback: actions correlated over time),
``s = --policy-scale`` (1.0) and ``σ = --noise`` (0.3) in action units (the env applies
``q_des = q_nominal + 0.4 a``). With s = 0.5 the joint-position and joint-velocity limits are
never reached, so two of the ten cost-to-go targets are identically 0; with s = 1 about 2/3 of the
envs touch them and the robot falls about once per 300 steps (falls are terminations, and
realistic for an early policy). Critic inputs: ``observation`` and ``privileged`` (the teacher's
critic sees both), concatenated. Split by env: the last ``--holdout`` (20 %) of the N envs are
held out, the others train: independent trajectories, no leakage between correlated neighbours.
The defaults (64 × 3000 frames, 60 iterations) are sized against over-fitting the fixed data
set: with 64 × 1000 frames the held-out NMSE of the critics bottoms out near iteration 10-20
(≈ 0.79) and the multi-head critic's passes the training-mean baseline (1.02) by iteration 80
(1.13 at 100), while with 64 × 3000 frames the multi-head and matched critics stay at
≈ 0.75-0.76 from iteration 20 to 60 (baseline 1.00; measured once, seed 0).

Data, ``--source quadruped``: ``DMControlEnv("quadruped", "walk")``, a fixed random tanh MLP
policy plus Gaussian noise (σ = ``--noise`` × half the action range), one env; split in time at
the episode boundary nearest ``(1 − holdout)`` of the steps (first part trains).

Targets (both sources): Monte-Carlo discounted cost-to-go ``G_t = Σ_j γ^j c_{t+j}`` per cost,
cut at episode ends (γ = 0.99), computed by ``MultiCostGAE(gamma, lmbda=1)`` on zero value
predictions along each env's time dim (then ``cost_value_target`` is exactly that return).
Terminations (falls) are true ends: their rows are kept. Truncations (time limit, a simulation
blow-up that was reset, the end of the collected data, and for the quadruped the split point)
leave the last ``--tail`` steps before them with a cut-off return that their state cannot
predict: those rows are left out of training and of the held-out set. Inputs and (per head)
targets are standardised with the training set's mean/std (a feature or target that is constant
in training is only centred): the cost-to-go of different constraints spans several orders of
magnitude, which an output layer initialised near 0 would otherwise spend the whole budget
drifting towards (``--no-target-norm`` trains on the raw targets). The normalised held-out loss
does not change under that affine map. A head whose targets are constant (training or held-out)
has no defined NMSE; it is reported as NaN and left out of the mean.

Training: Adam (``--lr``), loss ``ValueAndCostCriticLoss(None, critic)`` (per-head MSE divided by
the minibatch target variance, mean over heads: what the library trains with). One iteration =
``--steps`` minibatch steps of ``--batch-size`` rows (default 40 × 512, the paper's public code's 40
critic iterations), the same minibatches for the three critics. Iterations are interleaved
round-robin over the critics so that load from other processes hits all three alike; the time of
an iteration covers forward, backward and Adam steps (minibatch gathering is shared and not
timed); the first iteration is a warm-up, the median of the others is reported.
Held-out loss after ``--iters`` iterations: per-head MSE divided by the held-out target
variance, averaged over heads (``heldout_nmse``, the training loss's measure on unseen data),
and the raw mean MSE (``heldout_mse``).

Writes ``benchmarks/results/cost_critic.{csv,md,png}`` (``$BENCH_RESULTS_DIR`` overrides the
folder). Run it on an otherwise idle machine: with ``--threads 2`` on 2 cores, another busy
process makes every op wait for its threads and the time ratios meaningless (the load average
is recorded with the machine info).

    python benchmarks/cost_critic.py                                     # full run (≈ 3-5 min on 2 cores)
    python benchmarks/cost_critic.py --iters 3 --frames 12800 --tail 50  # smoke test (≈ 15 s)
    python benchmarks/cost_critic.py --source quadruped                  # dm_control quadruped
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "disable")  # no display needed

import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # for _common, _cost_critic_data
from _common import (  # noqa: E402
    machine_info,
    markdown_table,
    save_plot,
    subplots,
    write_csv,
    write_markdown,
)
from _cost_critic_data import (  # noqa: E402, F401  (data sources, collection, targets)
    JOINT_RANGE,
    LEGGED_KEYS,
    OBS_KEYS,
    K,
    LeggedNoisyPolicy,
    NoisyRandomPolicy,
    QuadrupedSignals,
    collect_legged,
    collect_quadruped,
    cost_to_go,
    load_data,
    make_constraints,
    make_legged_env,
    make_quadruped_env,
    n_episodes,
    split_index,
)
from tensordict import TensorDictBase  # noqa: E402
from torch import nn  # noqa: E402
from tqdm import tqdm  # noqa: E402

from torchrl_cmdp.modules import (  # noqa: E402
    MultiHeadCostValue,
    SeparateCostValues,
    count_parameters,
    matched_separate_width,
)
from torchrl_cmdp.objectives import ValueAndCostCriticLoss  # noqa: E402


# ------------------------------------------------------------------------------ critics
def make_critics(
    in_keys: list[str], in_features: int, width: int, seed: int
) -> dict[str, nn.Module]:
    torch.manual_seed(seed)
    multi = MultiHeadCostValue(in_keys, K, in_features=in_features, num_cells=[width, width])
    torch.manual_seed(seed)
    separate = SeparateCostValues(in_keys, K, in_features=in_features, num_cells=[width, width])
    w = matched_separate_width(in_features, K, count_parameters(multi))
    torch.manual_seed(seed)
    matched = SeparateCostValues(in_keys, K, in_features=in_features, num_cells=[w, w])
    return {"multi_head": multi, "separate": separate, "separate_matched": matched}


def scores(
    pred: torch.Tensor, target: torch.Tensor, target_scale: torch.Tensor, active: torch.Tensor
) -> tuple[float, float, torch.Tensor]:
    """``(mean_k MSE_k / Var_k, mean_k MSE_k, [MSE_k / Var_k])`` over the rows of ``target``.

    ``MSE_k / Var_k`` does not change under the per-head standardisation of the targets; the
    raw MSE is in the constraints' units (squared), i.e. times ``target_scale²``. Heads that are
    not ``active`` (constant targets) get NaN and are left out of the first mean.
    """
    mse = (pred - target).pow(2).mean(0)
    nmse = torch.where(active, mse / target.var(0).clamp_min(1e-12), torch.nan)
    return nmse[active].mean().item(), (mse * target_scale.pow(2)).mean().item(), nmse


@torch.no_grad()
def evaluate(
    critic: nn.Module,
    held: TensorDictBase,
    in_keys: list[str],
    target_scale: torch.Tensor,
    active: torch.Tensor,
) -> tuple[float, float, torch.Tensor]:
    """Held-out :func:`scores` of ``critic``."""
    pred = critic(held.select(*in_keys).clone(False))["cost_value"]
    return scores(pred, held["cost_value_target"], target_scale, active)


def _widths(critic: nn.Module) -> str:
    net = critic.module
    if hasattr(net, "backbone"):
        cells = [m.out_features for m in net.backbone if isinstance(m, nn.Linear)]
        return f"[{', '.join(map(str, cells))}] + {K} heads"
    cells = [m.out_features for m in net.nets[0] if isinstance(m, nn.Linear)][:-1]
    return f"{K} × [{', '.join(map(str, cells))}]"


def _standardiser(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Training mean and std per column; a constant column keeps scale 1 (only centred)."""
    loc, std = x.mean(0), x.std(0)
    return loc, torch.where(std > 1e-6, std, torch.ones_like(std))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--source",
        choices=["legged", "quadruped"],
        default="legged",
        help="rollout data: this package's legged task, or dm_control's quadruped",
    )
    parser.add_argument(
        "--frames",
        type=int,
        default=None,
        help="env steps to collect (legged: N × T, rounded up to a multiple of N; "
        "default 192 000 = 64 × 3000 legged, 50 000 quadruped)",
    )
    parser.add_argument("--num-envs", type=int, default=64, help="legged: parallel envs N")
    parser.add_argument("--iters", type=int, default=60, help="training iterations per critic")
    parser.add_argument("--steps", type=int, default=40, help="minibatch steps per iteration")
    parser.add_argument("--batch-size", type=int, default=512, help="minibatch rows")
    parser.add_argument("--width", type=int, default=256, help="hidden width (2 layers)")
    parser.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate")
    parser.add_argument("--gamma", type=float, default=0.99, help="discount of the cost-to-go")
    parser.add_argument("--tail", type=int, default=300, help="steps before a truncation left out")
    parser.add_argument(
        "--holdout",
        type=float,
        default=0.2,
        help="held-out fraction (legged: of the envs; quadruped: in time)",
    )
    parser.add_argument(
        "--noise",
        type=float,
        default=0.3,
        help="policy noise σ (legged: action units; quadruped: × half range)",
    )
    parser.add_argument(
        "--policy-scale", type=float, default=1.0, help="legged: s in a = s·tanh(MLP(o)) + σε"
    )
    parser.add_argument("--eval-every", type=int, default=5, help="held-out curve period (iters)")
    parser.add_argument(
        "--no-target-norm",
        dest="target_norm",
        action="store_false",
        help="train on the raw cost-to-go instead of per-head standardised targets",
    )
    parser.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.iters < 2:
        parser.error("--iters must be ≥ 2 (the first iteration is a warm-up)")
    if args.frames is None:
        args.frames = 192_000 if args.source == "legged" else 50_000
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    t_start = time.perf_counter()
    load_start = machine_info()["load_avg_1_5_15min"]

    # -- data -------------------------------------------------------------------------------
    src = load_data(args)
    data, constraints, in_keys = src["data"], src["constraints"], src["in_keys"]
    data.set("cost_value_target", src["target"])
    train = data.select(*in_keys, "cost_value_target")[src["train"]]
    held = data.select(*in_keys, "cost_value_target")[src["held"]]
    if train.shape[0] < args.batch_size or held.shape[0] < 2:
        raise SystemExit(
            f"too little data: {train.shape[0]} training / {held.shape[0]} held-out rows "
            f"(raise --frames or lower --tail / --batch-size)"
        )
    train_target_raw = train["cost_value_target"].clone()
    held_target_raw = held["cost_value_target"].clone()
    # heads with constant targets have no NMSE (e.g. a limit never reached in a short run)
    active = (train_target_raw.std(0) > 1e-6) & (held_target_raw.var(0) > 1e-12)
    if not active.all():
        off = [c for c, a in zip(constraints.names, active.tolist()) if not a]
        print(f"constant cost-to-go (no NMSE, left out of the mean): {off}")
    keys = [*in_keys, "cost_value_target"] if args.target_norm else in_keys
    scales = {}
    for key in keys:  # standardise with the training statistics
        loc, scale = _standardiser(train[key])
        train.set(key, (train[key] - loc) / scale)
        held.set(key, (held[key] - loc) / scale)
        scales[key] = scale
    target_scale = scales.get("cost_value_target", torch.ones(K))
    N, T = data.shape
    print(
        f"{N} × {T} frames ({n_episodes(data)} episodes): "
        f"{train.shape[0]} training / {held.shape[0]} held-out rows"
    )

    # -- critics ----------------------------------------------------------------------------
    in_features = sum(train[k].shape[-1] for k in in_keys)
    critics = make_critics(in_keys, in_features, args.width, args.seed)
    losses = {n: ValueAndCostCriticLoss(None, c) for n, c in critics.items()}
    optims = {n: torch.optim.Adam(c.parameters(), lr=args.lr) for n, c in critics.items()}
    names = list(critics)
    times: dict[str, list[float]] = {n: [] for n in names}
    train_loss: dict[str, list[float]] = {n: [] for n in names}

    def heldout(critic):
        return evaluate(critic, held, in_keys, target_scale, active)

    curve: dict[str, list[tuple[int, float]]] = {
        n: [(0, heldout(c)[0])] for n, c in critics.items()
    }

    gen = torch.Generator().manual_seed(args.seed)
    n_train, per_iter = train.shape[0], args.steps * args.batch_size
    stream = torch.empty(0, dtype=torch.long)
    for it in tqdm(range(args.iters), desc="train", unit="iter"):
        while stream.numel() < per_iter:  # epochs of shuffled rows, shared by the critics
            stream = torch.cat([stream, torch.randperm(n_train, generator=gen)])
        idx, stream = stream[:per_iter].view(args.steps, args.batch_size), stream[per_iter:]
        minibatches = [train[i] for i in idx]
        for name in names[it % len(names) :] + names[: it % len(names)]:  # rotate the order
            loss_fn, opt = losses[name], optims[name]
            total = 0.0
            t0 = time.perf_counter()
            for mb in minibatches:
                loss = loss_fn(mb)["loss_cost_value"]
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += loss.detach()
            times[name].append(time.perf_counter() - t0)
            train_loss[name].append(float(total) / args.steps)
        if (it + 1) % args.eval_every == 0 or it + 1 == args.iters:
            for name, critic in critics.items():
                curve[name].append((it + 1, heldout(critic)[0]))

    # -- results ----------------------------------------------------------------------------
    rows, per_head = [], []
    for name, critic in critics.items():
        nmse, mse, heads = heldout(critic)
        timed = times[name][1:]  # the first iteration is a warm-up
        rows.append(
            {
                "critic": name,
                "layers": _widths(critic),
                "params": count_parameters(critic),
                "time_per_iter_s": statistics.median(timed),
                "time_min_s": min(timed),
                "time_max_s": max(timed),
                "train_loss": train_loss[name][-1],
                "heldout_nmse": nmse,
                "heldout_mse": mse,
                **{f"nmse/{c}": v for c, v in zip(constraints.names, heads.tolist())},
            }
        )
        per_head.append(
            {"critic": name, **{c: v for c, v in zip(constraints.names, heads.tolist())}}
        )
    ref = next(r for r in rows if r["critic"] == "separate")
    for r in rows:
        r["params_vs_separate"] = r["params"] / ref["params"]
        r["time_vs_separate"] = r["time_per_iter_s"] / ref["time_per_iter_s"]
        r["nmse_vs_separate"] = r["heldout_nmse"] / ref["heldout_nmse"]
    # the "predict the training mean" baseline (NMSE ≈ 1; a critic must beat it)
    held_target = held["cost_value_target"]
    base_pred = train["cost_value_target"].mean(0).expand_as(held_target)
    b_nmse, b_mse, b_heads = scores(base_pred, held_target, target_scale, active)
    baseline = {
        "critic": "train_mean",
        "layers": "training mean",
        "params": 0,
        "heldout_nmse": b_nmse,
        "heldout_mse": b_mse,
        "nmse_vs_separate": b_nmse / ref["heldout_nmse"],
        **{f"nmse/{c}": v for c, v in zip(constraints.names, b_heads.tolist())},
    }
    per_head.append(
        {"critic": "train_mean", **{c: v for c, v in zip(constraints.names, b_heads.tolist())}}
    )
    mh = next(r for r in rows if r["critic"] == "multi_head")
    goals = [
        ("parameters ≤ 0.15× K separate", mh["params_vs_separate"], 0.15),
        ("time per iteration ≤ 0.5× K separate", mh["time_vs_separate"], 0.5),
        ("held-out loss ≤ 1.1× K separate", mh["nmse_vs_separate"], 1.1),
    ]
    beat = [r["critic"] for r in rows if r["heldout_nmse"] < b_nmse]
    wall = time.perf_counter() - t_start

    write_csv([*rows, baseline], "cost_critic")
    table_cols = [
        "critic",
        "layers",
        "params",
        "params_vs_separate",
        "time_per_iter_s",
        "time_min_s",
        "time_vs_separate",
        "heldout_nmse",
        "nmse_vs_separate",
        "heldout_mse",
        "train_loss",
    ]
    cost = data["next", "cost"].reshape(-1, K)
    data_rows = [
        {
            "constraint": c.name,
            "kind": c.kind,
            "unit": c.unit,
            "limit": c.limit,
            "mean cost/step": cost[:, k].mean().item(),
            "steps with cost ≠ 0": (cost[:, k] != 0).float().mean().item(),
            "held-out target mean": held_target_raw[:, k].mean().item(),
            "held-out target std": held_target_raw[:, k].std().item(),
        }
        for k, c in enumerate(constraints)
    ]
    target_note = (
        "standardised per head with training statistics (value normalisation; NMSE is unchanged "
        "by it, raw MSE is in the constraints' units)"
        if args.target_norm
        else "raw (`--no-target-norm`)"
    )
    goal_lines = "\n".join(
        f"- {'✓' if v <= lim else '✗'} multi-head {text}: {v:.3f}" for text, v, lim in goals
    )
    baseline_line = (
        f"- training-mean baseline held-out NMSE {b_nmse:.3f}; critics below it: "
        f"{', '.join(beat) if beat else 'none (the critics have not learnt to generalise)'}"
    )
    inactive = [c for c, a in zip(constraints.names, active.tolist()) if not a]
    inactive_note = (
        f" Constant cost-to-go, no NMSE (NaN, left out of the mean): {', '.join(inactive)}."
        if inactive
        else ""
    )
    notes = f"""
## Goals (multi-head vs K separate)

{goal_lines}
{baseline_line}

`params`: trainable scalars (`count_parameters`). `time_per_iter_s`: median seconds of one
iteration = {args.steps} Adam steps on minibatches of {args.batch_size} (forward + backward + step;
iteration 1 of {args.iters} is a warm-up and left out; `time_min_s` the fastest, max in the CSV), the three critics
interleaved round-robin on the same minibatches, `torch.set_num_threads({args.threads})`.
`heldout_nmse`: after {args.iters} iterations, per-head held-out MSE divided by the held-out
target variance, mean over the {K} heads (the training loss's measure on unseen data; 1 = predicting
the held-out mean); `heldout_mse`: the raw mean of the per-head MSEs (unit²; dominated by the heads with
large targets). `train_loss`: `ValueAndCostCriticLoss` (per-head MSE / minibatch target variance)
averaged over the last iteration. `separate_matched`: K separate networks with the width
`matched_separate_width` gives for the multi-head critic's parameter count. `train_mean`: every
held-out row predicted by the training targets' mean (in the CSV; NMSE ≈ 1 plus the train/held-out
shift of the mean).{inactive_note}

## Data

{src["desc"]}
Targets: Monte-Carlo discounted cost-to-go (γ = {args.gamma}, `MultiCostGAE(lmbda=1)` on zero
values along each env's time dim), cut at episode ends; rows within {args.tail} steps of a
truncation are dropped (their return is cut short), rows before a termination are kept.
{src["split_text"]}: {train.shape[0]} training rows, {held.shape[0]} held-out rows. Critic
inputs: {", ".join(in_keys)} ({in_features} features, standardised with training statistics);
targets {target_note}. Adam, lr {args.lr}, seed {args.seed}.
Total wall time of the run: {wall:.0f} s; load average (1/5/15 min) at its start:
{load_start}, at its end: see the machine info.

{markdown_table(data_rows)}

## Held-out NMSE per constraint

{markdown_table(per_head)}
"""
    write_markdown(
        [*rows, baseline],
        "cost_critic",
        f"Cost critics at K = {K}: multi-head vs K separate ({src['label']})",
        notes,
        columns=table_cols,
    )
    plot(rows, curve, goals, b_nmse, src["label"])
    print(markdown_table([*rows, baseline], table_cols))
    print(goal_lines)
    print(baseline_line)
    print(f"wall time {wall:.0f} s; machine {machine_info()['torch_threads']} threads")


def plot(
    rows: list[dict],
    curve: dict[str, list[tuple[int, float]]],
    goals,
    baseline_nmse: float,
    label: str,
) -> None:
    fig, axes = subplots(1, 4, figsize=(17, 3.8))
    names = [r["critic"] for r in rows]
    colors = {"multi_head": "tab:blue", "separate": "tab:gray", "separate_matched": "tab:orange"}
    panels = [
        ("params_vs_separate", "params", "parameters", "{:,.0f}"),
        ("time_per_iter_s", "time_per_iter_s", "time / iteration", "{:.3g} s"),
        ("nmse_vs_separate", "heldout_nmse", "held-out NMSE", "{:.3g}"),
    ]
    for ax, (ratio_key, abs_key, title, fmt), (_, _, goal) in zip(axes, panels, goals):
        ratio_key = ratio_key if ratio_key != "time_per_iter_s" else "time_vs_separate"
        vals = [r[ratio_key] for r in rows]
        bars = ax.bar(names, vals, color=[colors[n] for n in names])
        for bar, r in zip(bars, rows):
            ax.annotate(
                fmt.format(r[abs_key]),
                (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                ha="center",
                va="bottom",
                fontsize=8,
            )
        ax.axhline(goal, color="tab:red", ls="--", lw=1, label=f"goal ≤ {goal}×")
        ax.set_title(f"{title} (÷ K separate)")
        ax.tick_params(axis="x", labelsize=8)
        ax.set_ylim(0, max(max(vals), goal) * 1.18)
        ax.legend(fontsize=8, loc="upper left")
    ax = axes[-1]
    for name, points in curve.items():
        ax.plot(*zip(*points), label=name, color=colors[name])
    ax.axhline(baseline_nmse, color="k", ls=":", lw=1, label="training mean")
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_title("held-out NMSE")
    ax.legend(fontsize=8)
    fig.suptitle(f"Cost critics, K = {K}, {label}", fontsize=10)
    fig.tight_layout()
    save_plot(fig, "cost_critic")


if __name__ == "__main__":
    main()
