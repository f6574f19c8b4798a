"""Settings of the encoder and the Dreamer module trained inside PPO (paper section III-B)."""

from __future__ import annotations

from dataclasses import dataclass

from pepc_warp.models.variants import VARIANT_NAMES


@dataclass(frozen=True)
class DreamerConfig:
    """The encoder, the Dreamer (d, pi, r, V) and the extra dynamics variants trained on PPO's rollouts."""

    enabled: bool = True
    """False trains plain PPO (no encoder, no Dreamer, the actor sees proprioception only)."""
    dynamics: str = "ours"
    """Dynamics variant of the Dreamer whose dreams feed the actor (:data:`~pepc_warp.models.VARIANT_NAMES`)."""
    also_train: tuple[str, ...] = ()
    """Further dynamics variants fitted to the same rollouts, each with its own optimizer."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of every Dreamer network and dynamics model (the paper's Dreamer MLP)."""
    encoder_hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of the encoder."""
    activation: str = "tanh"
    horizon: int = 5
    """H of Algorithm 1: dreamt states appended to the actor's input."""
    learning_rate: float = 1.0e-3
    """Adam step size of every module."""
    num_learning_epochs: int = 1
    """Passes over each rollout."""
    num_mini_batches: int = 4
    """Mini-batches per pass."""
    max_grad_norm: float | None = 1.0
    """Gradient-norm clip per module (None: off)."""
    rollout_horizon: int = 1
    """Steps of the dynamics loss: 1 is the one-step loss of the paper; k > 1 trains the
    forward-trained variants (``onn``, ``delan``, ``ours``, ``lnn_forward``) on their k-step
    open-loop rollouts over each rollout's reset-free windows
    (:func:`pepc_warp.models.multistep.rollout_loss`), with the one-step loss's number of model
    steps per mini-batch; ``lnn_inverse`` and ``com_lnn`` keep the one-step loss. At most the
    rollout's steps per env."""
    rollout_ramp: int = 100
    """Dreamer updates (one per PPO iteration) over which the rollout loss's length grows linearly
    from 1 to :attr:`rollout_horizon` (:func:`~pepc_warp.models.multistep.ramped_horizon`): long
    rollouts of untrained models diverge. 0: the full length from the start."""
    cuda_graph: bool = True
    """On CUDA, compute the actor's Dreamer inputs (encoder + dream) from a CUDA graph while
    collecting, instead of ~2,400 eager launches per env step (:mod:`pepc_warp.models.graphed`)."""

    def __post_init__(self) -> None:
        for name in (self.dynamics, *self.also_train):
            if name not in VARIANT_NAMES:
                raise ValueError(f"unknown dynamics variant {name!r}; valid names: {', '.join(VARIANT_NAMES)}")
        if self.dynamics in self.also_train or len(set(self.also_train)) != len(self.also_train):
            raise ValueError(
                f"also_train {self.also_train} must not repeat a variant or the Dreamer's {self.dynamics!r}"
            )
        if self.horizon < 1 or self.num_learning_epochs < 1 or self.num_mini_batches < 1 or self.rollout_horizon < 1:
            raise ValueError("horizon, num_learning_epochs, num_mini_batches and rollout_horizon must be >= 1")
        if self.rollout_ramp < 0:
            raise ValueError(f"rollout_ramp must be >= 0, got {self.rollout_ramp}")
        if self.learning_rate <= 0:
            raise ValueError(f"learning_rate must be positive, got {self.learning_rate}")

    @property
    def variants(self) -> tuple[str, ...]:
        """Every dynamics variant trained: the Dreamer's first."""
        return (self.dynamics, *self.also_train)
