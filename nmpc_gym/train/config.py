"""Configuration of a DDPG run (:class:`DDPGConfig`); the CLI is generated from its fields.

Each field's help text is its entry in the ``Attributes:`` section of the docstring
(:func:`field_help`); CLI specifics (aliases, choices, whether a value is a path) are
the field's ``metadata``, read by :mod:`nmpc_gym.train.cli`.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["SELECT_ON", "DDPGConfig", "field_help", "load_params"]

#: Which evaluation selects the best checkpoint.
SELECT_ON = ("alone", "lqr", "both")


def _json_ready(value: Any, where: str) -> Any:
    """``value`` with dataclasses (e.g. ``PendubotParams``) as dicts, tuples and arrays as
    lists, checked to be JSON-serialisable (so cards and ``run.json`` can be written)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    if isinstance(value, dict):
        return {str(k): _json_ready(v, f"{where}[{k!r}]") for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    try:
        json.dumps(value)
    except (TypeError, ValueError) as exc:
        raise TypeError(
            f"DDPGConfig.{where}: {type(value).__name__} is not JSON-serialisable "
            "(pass plain numbers, strings, lists, dicts or dataclasses)"
        ) from exc
    return value


@dataclass
class DDPGConfig:
    """Configuration of :func:`~nmpc_gym.train.train_ddpg` (every field is a CLI option).

    Attributes:
        env_id: Gymnasium id of the env.
        steps: total environment steps.
        seed: seed of SB3, torch, the env and the exploration noise.
        out: output directory.
        net: hidden layer sizes of actor and critic.
        noise: standard deviation of the Gaussian exploration noise (normalised action).
        learning_rate: Adam learning rate of actor and critic.
        buffer_size: replay-buffer capacity (never saved).
        batch_size: minibatch size.
        gamma: discount factor.
        tau: soft target-update coefficient.
        train_freq: env steps between updates.
        gradient_steps: gradient steps per update.
        learning_starts: random-action steps before learning starts.
        env_kwargs: keyword arguments of ``gym.make`` as a JSON object, e.g. reward
            weights or robot parameters (``{"dt": 0.02, "params": {"m1": 0.3, "u_max": 6.0}}``);
            dataclass values (a ``PendubotParams``) are stored as dicts.
        eval_every: env steps between evaluations (0: only at the end).
        eval_episodes: seeded episodes per evaluation.
        eval_seed: reset seed of the first evaluation episode.
        final_episodes: episodes of the final re-evaluation of the best checkpoint, on
            seeds ``final_seed, final_seed + 1, ...`` disjoint from the selection seeds.
        final_seed: first seed of the final re-evaluation.
        checkpoint_every: env steps between checkpoints (0: none; default: ``eval_every``).
        tensorboard: tensorboard log directory (needs the ``tensorboard`` package).
        progress: show a progress bar.
        verbose: SB3 verbosity.
        command: the command line that started the run (recorded in the card; the CLI
            sets it; ``None``: the equivalent ``nmpc-gym train ddpg`` command is recorded).
        init_from: an SB3 DDPG zip whose actor/critic (and target) weights start the run
            (fine-tuning, e.g. an unshaped swing-up policy under a new reward).
        select_min_success: checkpoint selection: among evaluations with a success rate
            >= this, the smallest velocity-limit violation wins; if none reaches it, the
            highest success rate wins (ties: smaller violation, then return).
        upright_bonus: weight ``B`` of the training-side reward term
            ``B exp(-(q1^2 + q2^2) / (2 w^2))`` (angles wrapped), see
            :class:`~nmpc_gym.wrappers.shaping.UprightBonus`.
        bonus_width: its width ``w`` [rad].
        note: free text recorded in the card (e.g. the provenance of ``init_from``).
        eval_lqr: also evaluate the policy with the robot's LQR switch near the goal
            (:class:`~nmpc_gym.policies.SwitchingController`); its figures are the
            ``lqr_*`` columns of the curve.
        select_on: which evaluation picks the best checkpoint: ``alone`` (the policy by
            itself), ``lqr`` (with the LQR switch) or ``both`` (the smaller success rate
            and the larger violation of the two).
        lqr_assist: train with the LQR switch in the loop
            (:class:`~nmpc_gym.wrappers.shaping.LQRAssist`): the agent only has to bring
            the links into the LQR's entry region; use with ``select_on=lqr``.
        prefill_steps: before learning, fill the replay buffer with this many steps of the
            (initial, e.g. ``init_from``) deterministic actor plus the exploration noise,
            instead of starting from an empty buffer. For fine-tuning in a new env: with
            SB3's random warm-up (``learning_starts``) and an empty buffer the first
            updates fit the loaded critic to random-action data and the loaded swing-up
            collapses (measured through the filter: 0/20 after 2.5k steps). Use with
            ``learning_starts=0``.
        critic_warmup: gradient steps on the critic alone (actor frozen, critic target
            soft-updated) after the prefill and before learning, so the loaded critic is
            re-fitted to the new env before it steers the actor.
        policy_delay: critic updates per actor (and target) update (TD3-style delayed
            policy updates; SB3's DDPG uses 1).
        bc_weight: anchor the actor to the initial actor (``init_from``) when fine-tuning:
            the actor loss becomes ``-Q / mean|Q| + bc_weight * mean((pi(s) - pi_0(s))^2)``
            (the TD3+BC form, Fujimoto & Gu 2021, with the frozen initial actor ``pi_0`` in
            place of the data's actions), see
            :class:`~nmpc_gym.train.algorithms.AnchoredDDPG`; 0: SB3's plain DDPG update.
        fresh_optimizers: with ``init_from``, start new Adam optimizers instead of the
            moment estimates stored in the zip (they belong to the old run's gradients).
        params: robot parameter overrides, a JSON object or the path of a JSON file
            (e.g. ``{"m2": 0.15, "u_max": 4.0, "b1": 0.01}``), merged over
            ``env_kwargs["params"]`` (the env builds its model with them, e.g.
            ``Pendubot.make_params``; the card records the merged ``env_kwargs``).
        switch_entry: half-widths of the LQR switch's entry box, one per state component
            (default: the robot preset's); used by ``lqr_assist`` and the ``lqr``
            evaluations.
        switch_exit: half-widths of its exit box (default: the preset's exit box scaled
            like ``switch_entry``).
    """

    env_id: str = field(default="nmpc_gym/Pendubot-v0", metadata={"aliases": ("--env",)})
    steps: int = 100_000
    seed: int = 0
    out: str = field(default="runs/ddpg", metadata={"path": True})
    net: list[int] = field(default_factory=lambda: [64, 64])
    noise: float = 0.3
    learning_rate: float = field(default=1e-3, metadata={"aliases": ("--lr",)})
    buffer_size: int = 200_000
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    train_freq: int = 1
    gradient_steps: int = 1
    learning_starts: int = 1_000
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_every: int = 5_000
    eval_episodes: int = 20
    eval_seed: int = 10_000
    final_episodes: int = 50
    final_seed: int = 20_000
    checkpoint_every: int | None = None
    tensorboard: str | None = field(default=None, metadata={"path": True})
    progress: bool = True
    verbose: int = 0
    command: str | None = field(default=None, metadata={"cli": False})
    init_from: str | None = field(default=None, metadata={"path": True})
    select_min_success: float = 1.0
    upright_bonus: float = 0.0
    bonus_width: float = 0.1
    note: str | None = None
    eval_lqr: bool = True
    select_on: str = field(default="alone", metadata={"choices": SELECT_ON})
    lqr_assist: bool = False
    prefill_steps: int = 0
    critic_warmup: int = 0
    policy_delay: int = 1
    bc_weight: float = 0.0
    fresh_optimizers: bool = False
    params: str | None = None
    switch_entry: list[float] | None = None
    switch_exit: list[float] | None = None

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"DDPGConfig.steps must be >= 1, got {self.steps}")
        if not self.net or any(int(n) < 1 for n in self.net):
            raise ValueError(f"DDPGConfig.net must be positive layer sizes, got {self.net}")
        if self.noise < 0:
            raise ValueError(f"DDPGConfig.noise must be >= 0, got {self.noise}")
        for name in (
            "eval_every",
            "eval_episodes",
            "final_episodes",
            "learning_starts",
            "prefill_steps",
            "critic_warmup",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"DDPGConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.select_on not in SELECT_ON:
            raise ValueError(
                f"DDPGConfig.select_on must be one of {SELECT_ON}, got {self.select_on!r}"
            )
        if self.select_on != "alone" and not self.eval_lqr:
            raise ValueError(f"DDPGConfig: select_on={self.select_on!r} needs eval_lqr=True")
        if self.train_freq < 1 or self.gradient_steps < 1:
            raise ValueError("DDPGConfig.train_freq and gradient_steps must be >= 1")
        if self.bc_weight < 0:
            raise ValueError(f"DDPGConfig.bc_weight must be >= 0, got {self.bc_weight}")
        if self.policy_delay < 1:
            raise ValueError(f"DDPGConfig.policy_delay must be >= 1, got {self.policy_delay}")
        if not isinstance(self.env_kwargs, dict):
            raise TypeError(
                f"DDPGConfig.env_kwargs must be a dict, got {type(self.env_kwargs).__name__}"
            )
        self.env_kwargs = _json_ready(self.env_kwargs, "env_kwargs")
        if self.params is not None:
            over = load_params(self.params)
            base = self.env_kwargs.get("params") or {}
            if not isinstance(base, dict):
                raise TypeError(
                    "DDPGConfig.env_kwargs['params'] must be a JSON object to merge --params "
                    f"into, got {type(base).__name__}"
                )
            self.env_kwargs = {**self.env_kwargs, "params": {**base, **over}}
        for name in ("switch_entry", "switch_exit"):
            v = getattr(self, name)
            if v is not None:
                v = [float(a) for a in v]
                if not v or not all(np.isfinite(a) and a > 0 for a in v):
                    raise ValueError(
                        f"DDPGConfig.{name} must be positive finite half-widths, got {v}"
                    )
                setattr(self, name, v)
        if self.switch_exit is not None and self.switch_entry is None:
            raise ValueError("DDPGConfig.switch_exit needs switch_entry")
        if self.switch_exit is not None:
            assert self.switch_entry is not None
            if len(self.switch_exit) != len(self.switch_entry) or any(
                x < e for x, e in zip(self.switch_exit, self.switch_entry, strict=False)
            ):
                raise ValueError(
                    "DDPGConfig.switch_exit must have switch_entry's length and be >= it "
                    f"componentwise, got {self.switch_exit} vs {self.switch_entry}"
                )
        self.net = [int(n) for n in self.net]


def load_params(text: str) -> dict[str, Any]:
    """Robot parameter overrides from ``text``: a JSON object, or the path of a file holding
    one (``--params FILE|JSON``).

    Raises:
        ValueError: for text that is neither a readable file nor JSON, or JSON that is not
            an object.
    """
    from pathlib import Path

    src = str(text).strip()
    where = "DDPGConfig.params"
    if not src.startswith("{"):
        path = Path(src).expanduser()
        if not path.is_file():
            raise ValueError(f"{where}: {text!r} is neither a JSON object nor an existing file")
        src = path.read_text()
        where = f"DDPGConfig.params ({path})"
    try:
        value = json.loads(src)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{where}: not valid JSON ({exc})") from exc
    if not isinstance(value, dict):
        raise ValueError(f"{where}: must be a JSON object of parameter overrides, got {value!r}")
    return _json_ready(value, "params")


def field_help() -> dict[str, str]:
    """Each :class:`DDPGConfig` field's entry of the ``Attributes:`` docstring section
    (one line, markup stripped): the CLI's help texts."""
    doc = inspect.cleandoc(DDPGConfig.__doc__ or "")
    body = doc.split("Attributes:", 1)[1]
    out: dict[str, str] = {}
    name = None
    for line in body.splitlines():
        m = re.match(r"^ {4}(\w+): (.*)$", line)
        if m:
            name, text = m.groups()
            out[name] = text
        elif name is not None and line.startswith(" " * 8):
            out[name] += " " + line.strip()
        elif line.strip():
            name = None
    return {k: re.sub(r":\w+:`~?([^`]+)`|``([^`]+)``", _plain, v) for k, v in out.items()}


def _plain(m: re.Match[str]) -> str:
    if m.group(1) is not None:
        return m.group(1).rsplit(".", 1)[-1]
    return m.group(2)
