"""Export parity: TorchScript and ONNX outputs equal the PyTorch modules within 1e-5."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_cmdp.modules import StudentActor, TeacherActor
from torchrl_cmdp.training.export import StudentPolicy, TeacherPolicy, export_policy

pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")
OBS, PRIV, ACT, HID = 20, 9, 6, 16


def _teacher():
    torch.manual_seed(0)
    actor = TeacherActor(OBS, PRIV, ACT, actor_cells=[32, 16], encoder_cells=[16], latent_dim=4)
    for p in actor.parameters():  # not the near-zero initial last layer: outputs must vary
        p.data.normal_(0, 0.3)
    return actor


def _student():
    torch.manual_seed(1)
    actor = StudentActor(OBS, ACT, latent_dim=4, hidden_size=HID, actor_cells=[32])
    for p in actor.parameters():
        p.data.normal_(0, 0.3)
    return actor


def test_teacher_policy_is_the_actor_mean_and_exports_match(tmp_path):
    actor = _teacher()
    obs, priv = torch.randn(7, OBS), torch.randn(7, PRIV)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        ref = actor(TensorDict({"observation": obs, "privileged": priv}, [7]))["action"]
    policy = TeacherPolicy(actor)
    torch.testing.assert_close(policy(obs, priv), ref)
    paths = export_policy(policy, tmp_path / "teacher", obs_dim=OBS, privileged_dim=PRIV)
    ts = torch.jit.load(str(paths["torchscript"]))
    sess = ort.InferenceSession(str(paths["onnx"]))
    for batch in (1, 7, 33):  # the batch dimension is dynamic
        o, p = torch.randn(batch, OBS), torch.randn(batch, PRIV)
        want = policy(o, p)
        assert float((ts(o, p) - want).abs().max()) <= 1e-5
        got = sess.run(None, {"observation": o.numpy(), "privileged": p.numpy()})[0]
        assert float((torch.from_numpy(got) - want).abs().max()) <= 1e-5


def test_student_policy_steps_like_the_recurrent_actor_and_exports_match(tmp_path):
    actor = _student()
    policy = StudentPolicy(actor)
    B, T = 3, 5
    obs = torch.randn(T, B, OBS)
    h_td = torch.zeros(B, 1, HID)
    h_pol = torch.zeros(B, 1, HID)
    for t in range(T):  # the exported step = the torchrl actor in deterministic mode
        td = TensorDict(
            {
                "observation": obs[t],
                "is_init": torch.full((B, 1), t == 0),
                "student_hidden_state": h_td,
            },
            [B],
        )
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = actor(td)
        loc, h_pol = policy(obs[t], h_pol)
        torch.testing.assert_close(loc, out["action"], atol=1e-6, rtol=1e-6)
        h_td = out["next", "student_hidden_state"]
        torch.testing.assert_close(h_pol, h_td, atol=1e-6, rtol=1e-6)
    paths = export_policy(policy, tmp_path / "student", obs_dim=OBS)
    ts = torch.jit.load(str(paths["torchscript"]))
    sess = ort.InferenceSession(str(paths["onnx"]))
    o, h = torch.randn(9, OBS), torch.randn(9, 1, HID)
    want_a, want_h = policy(o, h)
    got_a, got_h = ts(o, h)
    assert (
        float((got_a - want_a).abs().max()) <= 1e-5 and float((got_h - want_h).abs().max()) <= 1e-5
    )
    ga, gh = sess.run(None, {"observation": o.numpy(), "hidden": h.numpy()})
    assert float((torch.from_numpy(ga) - want_a).abs().max()) <= 1e-5
    assert float((torch.from_numpy(gh) - want_h).abs().max()) <= 1e-5
