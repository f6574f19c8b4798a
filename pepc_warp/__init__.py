"""pepc-warp: physics-embedded learned dynamics with RL and inverse-dynamics MPC for the Go1."""

__version__ = "0.1.0"
