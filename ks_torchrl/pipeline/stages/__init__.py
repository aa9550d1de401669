"""The training stages a recipe lists (``stages: [ddpg, apg]``), each behind the protocol of
:mod:`ks_torchrl.pipeline.stages.base`, and the runner's registry of them by name."""
from .apg import APGStage
from .base import Policy, Stage, StageBase
from .ddpg import DDPGStage
from .pretrain import PretrainStage
from .distill import DistillStage
from .shac import SHACStage
from .teacher import TeacherStage

#: The stages by their name in ``stages:`` (the schema's ``STAGE_SECTIONS`` lists the same names).
STAGES = {stage.name: stage for stage in (TeacherStage, PretrainStage, DDPGStage, APGStage, SHACStage, DistillStage)}

__all__ = ["APGStage", "DDPGStage", "DistillStage", "Policy", "PretrainStage", "SHACStage", "STAGES", "Stage", "StageBase", "TeacherStage"]
