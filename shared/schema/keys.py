"""Every Zenoh key expression, built here and nowhere else.

Usage::

    transitions(run, source)      # dextairity/<run>/transitions/<source>   actor -> learner
    transitions(run, "*")         # what the learner subscribes to
    episodes(run, source)         # dextairity/<run>/episodes/<source>      actor -> learner
    views(run, source)            # dextairity/<run>/views/<source>         actor -> learner
    acks(run, actor)              # dextairity/<run>/acks/<actor>           learner -> actor
    weights(run)                  # dextairity/<run>/weights                learner -> actors (put)
    weights_latest(run)           # dextairity/<run>/weights/latest         queryable
    metrics(run)                  # dextairity/<run>/metrics
    run_end(run)                  # dextairity/<run>/end                    learner -> sources
    alive(run, role, source)      # dextairity/<run>/alive/<role>/<source>  liveliness tokens

The last chunk of a transitions, views or episodes key is the sender: the learner refuses a message
whose header names another source.
"""

from __future__ import annotations

from shared.validation import check_id

ROOT = "dextairity"
ROLES = ("actor", "learner", "bridge")


def _chunk(name: str, value: str, wildcard: bool = True) -> str:
    if wildcard and value == "*":
        return value
    check_id(name, value)
    return value


def transitions(run: str, source: str) -> str:
    return f"{ROOT}/{_chunk('run', run, False)}/transitions/{_chunk('source', source)}"


def episodes(run: str, source: str) -> str:
    return f"{ROOT}/{_chunk('run', run, False)}/episodes/{_chunk('source', source)}"


def views(run: str, source: str) -> str:
    return f"{ROOT}/{_chunk('run', run, False)}/views/{_chunk('source', source)}"


def acks(run: str, actor: str) -> str:
    return f"{ROOT}/{_chunk('run', run, False)}/acks/{_chunk('actor', actor)}"


def weights(run: str) -> str:
    return f"{ROOT}/{_chunk('run', run, False)}/weights"


def weights_latest(run: str) -> str:
    return f"{weights(run)}/latest"


def metrics(run: str) -> str:
    return f"{ROOT}/{_chunk('run', run, False)}/metrics"


def run_end(run: str) -> str:
    return f"{ROOT}/{_chunk('run', run, False)}/end"


def alive(run: str, role: str, source: str) -> str:
    if role not in ROLES and role != "*":
        raise ValueError(f"role = {role!r}: expected one of {list(ROLES)}")
    return f"{ROOT}/{_chunk('run', run, False)}/alive/{role}/{_chunk('source', source)}"


def source_of(key: str) -> str:
    """The sender chunk of a transitions, episodes or alive key."""
    return str(key).rsplit("/", 1)[-1]


def role_of(key: str) -> str:
    """The role chunk of an alive key (``.../alive/<role>/<source>``)."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[-3] != "alive":
        raise ValueError(f"key {key!r}: expected .../alive/<role>/<source>")
    return parts[-2]
