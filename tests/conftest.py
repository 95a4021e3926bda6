import os
import warnings

# Headless: keep dm_control/mujoco from trying an X display.
os.environ.setdefault("MUJOCO_GL", "disable")
warnings.filterwarnings("ignore", message=".*DISPLAY.*")

import pytest  # noqa: E402
import torch  # noqa: E402


@pytest.fixture(autouse=True)
def _seed_and_threads():
    torch.manual_seed(0)
    yield
