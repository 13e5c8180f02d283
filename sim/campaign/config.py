"""The campaign file: trial classes and their counts (``rlpf-dock campaign RUN.yaml``).

.. code-block:: yaml

    name: docking-classes
    classes:
      - name: random           # unique; a trial's key is "<class>/<seed>"
        scenario: bench:random # bench:<random|row2|row3|obstacle|wall>, docking-random or a
        trials: 600            #   catalogue scene (rlpf-dock scenario list)
        first_seed: 0          # bench:<class>: the class's seeds 5 k + i, k >= first_seed;
        param_error: 0.2       #   else seeds first_seed, first_seed + 1, ...
        faults: {laser_dropout: {bursts: 2}}   # sim.closed_loop.faults.FaultsConfig

Read with Drake's typed loader (an int field refuses 2.7, unknown keys are errors); every
error names the file and the field (:class:`CampaignConfigError`).
"""

# (no ``from __future__ import annotations``: Drake's typed YAML loader reads the field
# types of these dataclasses at run time)
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

from models.errors import RlpfDockError
from sim.closed_loop.faults import FaultConfigError, FaultsConfig


class CampaignConfigError(RlpfDockError, ValueError):
    """A malformed campaign file (names the file, the field, the value and the rule)."""


@dataclass
class TrialClass:
    """One class of trials: a scenario family, its seeds and how the trials are run."""

    name: str = ""
    scenario: str = "bench:random"
    trials: int = 10
    first_seed: int = 0
    seeds: list[int] = field(default_factory=list)  # explicit seeds (instead of trials)
    scanner: str = "s300"
    camera: bool = False
    param_error: float = 0.2  # plant parameters off from the controller's by up to this
    timeout: float = 0.0  # s of simulated time (0: the controller's timeout)
    faults: FaultsConfig = field(default_factory=FaultsConfig)

    def seed_list(self) -> list[int]:
        """The trial seeds of this class, in order."""
        if self.seeds:
            return [int(s) for s in self.seeds]
        from sim.closed_loop.scenario import BENCH_CLASSES

        if self.scenario.startswith("bench:"):
            k = BENCH_CLASSES.index(self.scenario.split(":", 1)[1])
            n = len(BENCH_CLASSES)
            return [n * (self.first_seed + i) + k for i in range(self.trials)]
        return [self.first_seed + i for i in range(self.trials)]


@dataclass
class CampaignConfig:
    """A campaign: its name and trial classes."""

    name: str = "campaign"
    classes: list[TrialClass] = field(default_factory=list)

    def validate(self, where: str = "campaign") -> "CampaignConfig":
        from sim.closed_loop.scenario import BENCH_CLASSES
        from sim.scenarios import scenario_names

        if not self.classes:
            raise CampaignConfigError(f"{where}: classes: at least one trial class is needed")
        seen = set()
        for i, c in enumerate(self.classes):
            at = f"{where}: classes[{i}]"
            if not c.name or "/" in c.name:
                raise CampaignConfigError(f"{at}.name must be a non-empty name without '/', "
                                          f"got {c.name!r}")
            if c.name in seen:
                raise CampaignConfigError(f"{at}.name {c.name!r} is used twice")
            seen.add(c.name)
            sc = c.scenario
            ok = (sc.startswith("bench:") and sc.split(":", 1)[1] in BENCH_CLASSES) or \
                sc in ("docking-random", "docking-bench") or sc in scenario_names()
            if not ok:
                raise CampaignConfigError(
                    f"{at}.scenario {sc!r} is not bench:<{'|'.join(BENCH_CLASSES)}>, "
                    f"docking-random, docking-bench or a catalogue scene")
            if c.trials < 0 or c.first_seed < 0 or any(s < 0 for s in c.seeds):
                raise CampaignConfigError(f"{at}: trials, first_seed and seeds must be >= 0")
            if not 0.0 <= c.param_error <= 0.5 or c.timeout < 0:
                raise CampaignConfigError(f"{at}: param_error must be in [0, 0.5] and "
                                          f"timeout >= 0, got {c.param_error}, {c.timeout}")
            if len(set(c.seed_list())) != len(c.seed_list()):
                raise CampaignConfigError(f"{at}.seeds: a seed is listed twice")
            try:
                c.faults.validate(f"{at}.faults")
            except FaultConfigError as e:
                raise CampaignConfigError(str(e)) from None
        return self

    def as_dict(self) -> dict:
        return asdict(self)


def load_campaign(path: str | Path | None = None, text: str | None = None) -> CampaignConfig:
    """The campaign of a YAML file (or text); raises CampaignConfigError naming the field."""
    from pydrake.common.yaml import yaml_load_typed

    where = str(path) if path is not None else "campaign text"
    if path is not None and not Path(path).is_file():
        raise CampaignConfigError(f"cannot read campaign {path}: no such file")
    kw = {"filename": str(path)} if path is not None else {"data": text}
    try:
        cfg = yaml_load_typed(schema=CampaignConfig, **kw)
    except (RuntimeError, ValueError, TypeError, AssertionError, yaml.YAMLError) as e:
        raise CampaignConfigError(f"{where}: {e}") from None
    return cfg.validate(where)
