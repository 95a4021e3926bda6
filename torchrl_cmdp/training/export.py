"""Deployment export of the teacher and student actors: plain tensor modules → TorchScript, ONNX.

A robot runs the *mean* action, so the exported graphs are the deterministic policies:

* :class:`TeacherPolicy` — ``(observation [B, O], privileged [B, P]) ↦ action mean [B, A]``;
* :class:`StudentPolicy` — ``(observation [B, O], hidden [B, 1, H]) ↦ (action mean [B, A],
  next hidden [B, 1, H])``, the layout torchrl's ``GRUModule`` keeps in the tensordict; start
  an episode with ``hidden = 0``.

:func:`export_policy` writes ``<stem>.pt`` (``torch.jit.trace``) and ``<stem>.onnx``
(``torch.onnx.export``, batch dimension dynamic) and checks both against the module.

Example:
    >>> import torch
    >>> from torchrl_cmdp.modules import TeacherActor
    >>> policy = TeacherPolicy(TeacherActor(10, 4, 3, actor_cells=[8], encoder_cells=[8]))
    >>> policy(torch.zeros(2, 10), torch.zeros(2, 4)).shape
    torch.Size([2, 3])
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from torchrl_cmdp.modules import StudentActor, TeacherActor

__all__ = ["StudentPolicy", "TeacherPolicy", "export_policy"]


class TeacherPolicy(nn.Module):
    """The teacher's mean action from observation and privileged information."""

    def __init__(self, actor: TeacherActor) -> None:
        super().__init__()
        self.net = actor.net

    def forward(self, observation: torch.Tensor, privileged: torch.Tensor) -> torch.Tensor:
        loc, _, _ = self.net(observation, privileged)
        return loc


class StudentPolicy(nn.Module):
    """One step of the student: GRU over the observation, latent, MLP head → mean action."""

    def __init__(self, actor: StudentActor) -> None:
        super().__init__()
        seq = actor.module[0]  # TensorDictSequential(gru, to_latent, head)
        self.gru = seq.module[0].gru
        self.to_latent = seq.module[1].module
        self.head = seq.module[2].module.module  # ConcatInputs → GaussianHead
        if self.gru.num_layers != 1:
            raise ValueError("StudentPolicy: export supports a one-layer GRU.")

    def forward(self, observation: torch.Tensor, hidden: torch.Tensor):
        out, h = self.gru(observation.unsqueeze(1), hidden.transpose(0, 1).contiguous())
        latent = self.to_latent(out[:, 0])
        loc, _ = self.head(torch.cat([observation, latent], dim=-1))
        return loc, h.transpose(0, 1)


def _example_inputs(policy: nn.Module, batch: int, obs_dim: int, second_dim: int):
    if isinstance(policy, StudentPolicy):
        return (torch.randn(batch, obs_dim), torch.randn(batch, 1, policy.gru.hidden_size))
    return (torch.randn(batch, obs_dim), torch.randn(batch, second_dim))


def export_policy(
    policy: TeacherPolicy | StudentPolicy,
    stem: str | Path,
    *,
    obs_dim: int,
    privileged_dim: int = 0,
    atol: float = 1e-5,
) -> dict[str, Path]:
    """Writes ``<stem>.pt`` and ``<stem>.onnx``; raises if either differs from ``policy`` by > atol.

    The ONNX file needs the ``onnx`` and ``onnxscript`` packages (``pip install -e .[export]``);
    the check runs it with ``onnxruntime`` when that is installed.
    """
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    policy = policy.eval()
    student = isinstance(policy, StudentPolicy)
    inputs = _example_inputs(policy, 4, obs_dim, privileged_dim)
    names_in = ["observation", "hidden"] if student else ["observation", "privileged"]
    names_out = ["action", "next_hidden"] if student else ["action"]
    with torch.no_grad():
        ref = policy(*inputs)
    ref = ref if isinstance(ref, tuple) else (ref,)

    paths = {"torchscript": stem.with_suffix(".pt"), "onnx": stem.with_suffix(".onnx")}
    with torch.no_grad():
        traced = torch.jit.trace(policy, inputs)
    traced.save(str(paths["torchscript"]))
    got = torch.jit.load(str(paths["torchscript"]))(*inputs)
    _check("TorchScript", ref, got if isinstance(got, tuple) else (got,), atol)

    batch = torch.export.Dim("batch", min=1)
    torch.onnx.export(
        policy,
        inputs,
        str(paths["onnx"]),
        input_names=names_in,
        output_names=names_out,
        dynamic_shapes={
            n: {0: batch} for n in ("observation", "hidden" if student else "privileged")
        },
        dynamo=True,
        external_data=False,
        verbose=False,
    )
    try:
        import onnxruntime as ort
    except ImportError:
        return paths
    sess = ort.InferenceSession(str(paths["onnx"]), providers=["CPUExecutionProvider"])
    got = sess.run(None, {n: x.numpy() for n, x in zip(names_in, inputs)})
    _check("ONNX", ref, tuple(torch.from_numpy(g) for g in got), atol)
    return paths


def _check(what: str, ref, got, atol: float) -> None:
    for r, g in zip(ref, got):
        err = float((r - g).abs().max())
        if not err <= atol:
            raise RuntimeError(
                f"export_policy: {what} output differs from the module by {err:.2e} > {atol}."
            )
