"""Activations of the learned networks as Warp functions: value and derivative of the
pre-activation ``z``, with torch's definitions.

Kernels dispatch on an integer id at run time (:func:`activate`, :func:`activate_grad`,
:data:`ACTIVATION_IDS`).
"""

from __future__ import annotations

import warp as wp

ACTIVATIONS = ("tanh", "elu", "softplus", "relu", "silu", "linear")
"""Activations the kernels implement (``linear`` is the output layer of every MLP)."""

ACTIVATION_IDS = {name: i for i, name in enumerate(ACTIVATIONS)}
"""Run-time id of each activation (the ``act`` argument of :func:`activate`)."""


@wp.func
def _tanh(z: float):
    return wp.tanh(z)


@wp.func
def _tanh_grad(z: float):
    t = wp.tanh(z)
    return 1.0 - t * t


@wp.func
def _elu(z: float):
    if z > 0.0:
        return 1.0 * z
    return wp.exp(z) - 1.0


@wp.func
def _elu_grad(z: float):
    if z > 0.0:
        return 1.0
    return wp.exp(z)


@wp.func
def softplus(z: float):
    """torch.nn.functional.softplus (beta 1, threshold 20)."""
    if z > 20.0:
        return 1.0 * z
    return wp.max(z, 0.0) + wp.log(1.0 + wp.exp(-wp.abs(z)))


@wp.func
def sigmoid(z: float):
    """The logistic function, evaluated without overflow."""
    if z >= 0.0:
        return 1.0 / (1.0 + wp.exp(-z))
    e = wp.exp(z)
    return e / (1.0 + e)


@wp.func
def _softplus_grad(z: float):
    if z > 20.0:
        return 1.0
    return sigmoid(z)


@wp.func
def _relu(z: float):
    return wp.max(z, 0.0)


@wp.func
def _relu_grad(z: float):
    if z > 0.0:
        return 1.0
    return 0.0


@wp.func
def _silu(z: float):
    return z * sigmoid(z)


@wp.func
def _silu_grad(z: float):
    g = sigmoid(z)
    return g * (1.0 + z * (1.0 - g))


@wp.func
def _linear(z: float):
    return 1.0 * z


@wp.func
def _linear_grad(z: float):
    return 1.0


@wp.func
def activate(act: int, z: float):
    """Activation ``act`` (an :data:`ACTIVATION_IDS` value) of ``z``."""
    if act == 0:
        return _tanh(z)
    if act == 1:
        return _elu(z)
    if act == 2:
        return softplus(z)
    if act == 3:
        return _relu(z)
    if act == 4:
        return _silu(z)
    return _linear(z)


@wp.func
def activate_grad(act: int, z: float):
    """Derivative of activation ``act`` at ``z``."""
    if act == 0:
        return _tanh_grad(z)
    if act == 1:
        return _elu_grad(z)
    if act == 2:
        return _softplus_grad(z)
    if act == 3:
        return _relu_grad(z)
    if act == 4:
        return _silu_grad(z)
    return _linear_grad(z)


@wp.func
def activate_grad_from(act: int, z: float, y: float):
    """Derivative of activation ``act`` at ``z`` given its value ``y = activate(act, z)``: tanh and
    elu reuse ``y`` (``1 - y^2``, ``y + 1`` below zero) instead of a second transcendental."""
    if act == 0:
        return 1.0 - y * y
    if act == 1:
        if z > 0.0:
            return 1.0
        return y + 1.0
    return activate_grad(act, z)
