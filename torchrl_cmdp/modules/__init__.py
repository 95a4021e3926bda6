"""Networks: cost critics and Gaussian actors (teacher / student)."""

from torchrl_cmdp.modules.actors import (
    ConcatInputs,
    GaussianHead,
    StudentActor,
    TeacherActor,
    TeacherActorNet,
    make_gaussian_actor,
)
from torchrl_cmdp.modules.critics import (
    MultiHeadCostNet,
    MultiHeadCostValue,
    SeparateCostNets,
    SeparateCostValues,
    count_parameters,
    matched_separate_width,
)
from torchrl_cmdp.modules.normalization import (
    NormalizedInputs,
    PopArtOutput,
    RunningNormalizer,
    update_running_normalizers,
)

__all__ = [
    "ConcatInputs",
    "GaussianHead",
    "MultiHeadCostNet",
    "MultiHeadCostValue",
    "NormalizedInputs",
    "PopArtOutput",
    "RunningNormalizer",
    "SeparateCostNets",
    "SeparateCostValues",
    "StudentActor",
    "TeacherActor",
    "TeacherActorNet",
    "count_parameters",
    "make_gaussian_actor",
    "matched_separate_width",
    "update_running_normalizers",
]
