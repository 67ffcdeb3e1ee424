"""The sim actor's config: where it sends (``SourceConfig``), what it simulates (``EnvConfig``)
and how many environments it runs (``envs``)."""

from __future__ import annotations

from dataclasses import dataclass, replace

from shared.acting.source import SourceConfig
from shared.envs.config import EnvConfig, bag_stage
from shared.options import nested, opt
from shared.seeds import ENV_SLOT_STRIDE, MAX_SLOTS
from shared.validation import check_range


@dataclass(frozen=True)
class ActorConfig:
    source: SourceConfig = nested(SourceConfig)
    env: EnvConfig = nested(EnvConfig)
    envs: int = opt(1)
    """Environments: K actor processes ID-0 .. ID-(K-1), child k in training slot
    SLOT + k x 1,000 (shared.seeds.env_slot)."""

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "source", replace(self.source, stage=bag_stage(self.env, self.source.stage))
        )
        check_range("envs", self.envs, lo=1, hi=MAX_SLOTS // ENV_SLOT_STRIDE)
        if self.envs > 1:
            check_range("slot", self.source.slot, lo=0, hi=ENV_SLOT_STRIDE - 1)
