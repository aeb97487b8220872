"""Reverse RL: an assembly policy trained from reversed disassembly experience.

:mod:`~reverse_rl.agents.rrl.corrected` reverses each episode on its own,
:mod:`~reverse_rl.agents.rrl.published` is the published update kept as an ablation,
:mod:`~reverse_rl.agents.rrl.trainer` composes PPO's parts into Reverse RL's trainer and
:mod:`~reverse_rl.agents.rrl.finetune` adds forward fine-tuning of its assembly learner.
"""

from reverse_rl.agents.rrl.finetune import FinetuneTrainer, make_finetune_train
from reverse_rl.agents.rrl.trainer import RRLTrainer, make_rrl_train

__all__ = ["FinetuneTrainer", "RRLTrainer", "make_finetune_train", "make_rrl_train"]
