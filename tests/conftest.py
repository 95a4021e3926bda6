import os
import warnings

# Headless: keep dm_control/mujoco from trying an X display.
os.environ.setdefault("MUJOCO_GL", "disable")
warnings.filterwarnings("ignore", message=".*DISPLAY.*")

import pytest  # noqa: E402
import torch  # noqa: E402

# Test tensors are small: one intra-op thread is as fast, and it cannot oversubscribe the cores
# that mujoco.rollout's threads (and anything else on a shared CI machine) are using.
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed_and_threads():
    torch.manual_seed(0)
    yield
