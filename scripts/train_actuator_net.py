"""Train the actuator network (Hwangbo et al. 2019) from logged motor data and save it for Go1Env.

    python scripts/train_actuator_net.py --data motor_log.npz --out actuator_net.pt
    python scripts/train.py --env actuator.kind=net --env actuator.net_checkpoint=actuator_net.pt

``--data``: an .npz with arrays ``pos_err``, ``vel`` and ``torque`` of shape (T, J): position
error (target - measured) [rad], joint velocity [rad/s] and measured torque [N m], sampled at
the physics rate (200 Hz). ``--synthetic-pd KP,KD`` instead makes such a log from an ideal PD
motor (with torque limits) driven by random targets, to check the pipeline. The last 20% of
the samples are held out; the script prints the held-out RMS error next to the torque's RMS.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def synthetic_pd_log(kp: float, kd: float, steps: int, joints: int, seed: int):
    import numpy as np

    from pepc_warp.robots import go1

    rng = np.random.default_rng(seed)
    t = np.arange(steps) * 0.005
    freq = rng.uniform(0.5, 3.0, (1, joints))
    phase = rng.uniform(0, 2 * np.pi, (1, joints))
    pos_err = 0.3 * np.sin(2 * np.pi * freq * t[:, None] + phase)
    vel = -np.gradient(pos_err, 0.005, axis=0) + rng.normal(0, 0.2, pos_err.shape)
    limit = np.resize(go1.TORQUE_LIMIT, joints)
    torque = np.clip(kp * pos_err - kd * vel, -limit, limit)
    return pos_err.astype(np.float32), vel.astype(np.float32), torque.astype(np.float32)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", type=Path, help=".npz with pos_err, vel, torque arrays (T, J)")
    src.add_argument("--synthetic-pd", metavar="KP,KD", help="make a log from an ideal PD motor")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    import numpy as np
    import torch

    from pepc_warp.envs.actuators import actuator_net_features, fit_actuator_net

    if args.data is not None:
        if not args.data.is_file():
            raise SystemExit(f"{args.data} does not exist")
        log = np.load(args.data)
        missing = [k for k in ("pos_err", "vel", "torque") if k not in log]
        if missing:
            raise SystemExit(f"{args.data} lacks arrays {missing} (needs pos_err, vel, torque of shape (T, J))")
        pos_err, vel, torque = log["pos_err"], log["vel"], log["torque"]
    else:
        kp, kd = (float(x) for x in args.synthetic_pd.split(","))
        pos_err, vel, torque = synthetic_pd_log(kp, kd, 3000, 8, args.seed)
    if not (pos_err.shape == vel.shape == torque.shape) or pos_err.ndim != 2:
        raise SystemExit(
            f"pos_err, vel, torque must share one (T, J) shape, got {pos_err.shape}, {vel.shape}, {torque.shape}"
        )
    feats = actuator_net_features(torch.tensor(pos_err), torch.tensor(vel))
    target = torch.tensor(torque[2:])
    split = int(0.8 * feats.shape[0])
    net, train_mse = fit_actuator_net(
        feats[:split], target[:split], epochs=args.epochs, batch_size=1024, seed=args.seed
    )
    with torch.no_grad():
        held_out = float(torch.sqrt(torch.mean((net(feats[split:]) - target[split:]) ** 2)))
    rms = float(torch.sqrt(torch.mean(target[split:] ** 2)))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    net.save(args.out)
    print(
        f"held-out torque RMS error {held_out:.3f} N m (torque RMS {rms:.3f} N m, train MSE {train_mse:.4f}); "
        f"saved {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
