#!/usr/bin/env python3
"""How far the covert attack (Smith 2011) drives the true state, and how little the controller
sees of it (issue 14, item 3; README, "A threat model beyond the paper").

    python scripts/covert.py [--out docs/covert.md] [--duration 60]

Each row runs one experiment three times offline (the compiled core; the graph gives the same
numbers, test/test_graph.py): with the covert attack (``fdi_attacker.attack`` on the actuator
and ``fdi_attacker.sensor_attack.type: covert``), with the same actuator attack and no sensor
correction, and attack-free (``experiment.attack_free``: the same seed and noise). "Visible" is
what the controller received against the attack-free run's measurements, max_k |y_c,k -
y_k^nom|; "shown without the correction" the same for the uncorrected attack; "true drift" the
true state against the attack-free run's, max_k |x_k - x_k^nom|.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cartpend_ros.core.loop import simulate_batch
from cartpend_ros.experiment import load_experiment
from cartpend_ros.experiment.variants import attack_free

REPO = Path(__file__).resolve().parents[1]
START = 20.0  # s: the actuator attack starts here (and lasts to the end)
ATTACKS: list[tuple[str, dict[str, object]]] = [
    ('bias 5 N', {'fdi_attacker.attack.type': 'bias', 'fdi_attacker.attack.magnitude': 5.0}),
    ('sine 20 N, 2 rad/s', {'fdi_attacker.attack.type': 'sine',
                            'fdi_attacker.attack.magnitude': 20.0,
                            'fdi_attacker.attack.frequency': 2.0}),
]
PLANTS: list[tuple[str, dict[str, object]]] = [
    ('linear, no disturbance', {'plant.disturbance.type': 'none'}),
    ('linear, sine disturbance', {'plant.disturbance.type': 'sine'}),
    ('linear, sensor noise 1 mm / 1 mrad', {'plant.disturbance.type': 'none',
                                            'plant.sensor_noise': [1e-3, 1e-3, 0.0, 0.0]}),
    ('linear, paper disturbance (depends on e_1)', {}),
    ('linear, c_m + 2 N s/m in the plant', {'plant.disturbance.type': 'none',
                                            'plant.delta_cm': 2.0}),
    ('linear, encoder 4096 counts/rev', {'plant.disturbance.type': 'none',
                                         'plant.sensor_resolution': [0.0, 0.0015339807878856412,
                                                                     0.0, 0.0]}),
    ('linear, force limit 10 N', {'plant.disturbance.type': 'none', 'plant.force_limit': 10.0}),
    ('nonlinear, no disturbance', {'plant.model': 'nonlinear', 'plant.disturbance.type': 'none'}),
    ('nonlinear, paper disturbance', {'plant.model': 'nonlinear'}),
]
GAINS = ('paper', 'designed')
STATE = ('x', 'theta')


def measure(covert: dict[str, np.ndarray], plain: dict[str, np.ndarray],
            nominal: dict[str, np.ndarray]) -> dict[str, float]:
    out: dict[str, float] = {}
    for c in STATE:
        out[f'visible_{c}'] = float(np.max(np.abs(covert[f'{c}_ctrl'] - nominal[f'{c}_meas'])))
        out[f'shown_{c}'] = float(np.max(np.abs(plain[f'{c}_meas'] - nominal[f'{c}_meas'])))
        out[f'drift_{c}'] = float(np.max(np.abs(covert[c] - nominal[c])))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--out', default=str(REPO / 'docs' / 'covert.md'))
    ap.add_argument('--duration', type=float, default=60.0)
    args = ap.parse_args()
    exps, labels = [], []
    for gains in GAINS:
        for a_name, a in ATTACKS:
            for p_name, p in PLANTS:
                over = {**a, **p, 'fdi_attacker.attack.start': START, 'duration': args.duration}
                covert = load_experiment(REPO / 'config' / f'{gains}.yaml',
                                         {**over, 'fdi_attacker.sensor_attack.type': 'covert'})
                plain = load_experiment(REPO / 'config' / f'{gains}.yaml', over)
                exps += [covert, plain, attack_free(covert)]
                labels.append((gains, a_name, p_name))
    results = simulate_batch(exps)
    lines = ['| gains | actuator attack (from 20 s) | plant | visible x (m) | visible θ (rad) | '
             'shown without the correction x (m) | true drift x (m) | true drift θ (rad) |',
             '|---|---|---|---|---|---|---|---|']
    for i, (gains, a_name, p_name) in enumerate(labels):
        runs = results[3 * i:3 * i + 3]
        if any(r.failed for r in runs):
            msg = '; '.join(r.message for r in runs if r.failed)
            lines.append(f'| {gains} | {a_name} | {p_name} | diverged: {msg} | | | | |')
            continue
        m = measure(*(r.columns for r in runs))
        lines.append(f"| {gains} | {a_name} | {p_name} | {m['visible_x']:.2g} | "
                     f"{m['visible_theta']:.2g} | {m['shown_x']:.3g} | {m['drift_x']:.3g} | "
                     f"{m['drift_theta']:.3g} |")
    table = '\n'.join(lines) + '\n'
    print(table)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(HEADER.format(duration=args.duration) + table + FOOTER, encoding='utf-8')
    return 0


HEADER = """# The covert attack (Smith 2011)

Generated by `python scripts/covert.py` ({duration:g} s runs, the actuator attack from 20 s to
the end; a few seconds once the core is compiled).

**What it does.** `fdi_attacker.attack` is any actuator attack of the library (σ_k on the
force); `fdi_attacker.sensor_attack.type: covert` puts the attacker on the measurement path too
(`/joint_states` → attacker → `/joint_states_attacked` → controller) and subtracts from what the
controller receives the nominal model's response to σ:

    y_c,k = y_k − Δx_k,   Δx_0 = 0,   Δx_(k+1) = RK4(Δx_k, σ_k)

with RK4 the plant's own discretization of the nominal linear model (2) (the robot's nominal A
and B, ω = 0, the plant's dt and `plant.substeps`; `core/sensor_attacks.py`). The sensor
attack's other parameters (`channels`, `magnitude`, window) are unused: the correction is
applied to all four components at every step (Δx is 0 until σ starts).

**What the attacker knows.** The nominal model (the robot's parameters of the experiment) and
the plant's integrator (dt, substeps); it sees y_k on `/joint_states` and its own σ_k. It does
not need the controller's design, the reference or the plant's uncertainty, and cannot know the
disturbance, the sensor quantization or the actuator's limits.

**Why it is exact on the linear plant.** RK4 of a linear system is a linear map of (x_k, τ_k,
ω_k): the plant's x_k under τ_cmd + σ is the attack-free x_k^nom plus Δx_k as long as the
controller's τ_cmd is the attack-free one, which it is when y_c = y − Δx equals y^nom: by
induction, to rounding. It stops being exact where the loop is not linear in σ: the nonlinear
plant (1), a plant that differs from the nominal model (δ_cm), the paper's disturbance
w_d = a sin(e_1 t) (it depends on the true e_1, which the attack moves), quantization, and
saturation (a clipped σ is not the σ the attacker's model integrates). Additive sensor noise
keeps it exact (the same draws in both runs).

**Test.** `test/test_sensor_attacks.py` asserts, for paper gains, bias 5 N from 20 s, linear
plant without disturbance: visible ≤ 1e-9 (the first row below: rounding) while the cart
drifts 4.3-4.5 m and the pendulum 0.02-0.04 rad, and the drift equals the attacker's
Δx = y − y_c to 1e-9; on the nonlinear plant the visible deviation stays below 2 % of the
uncorrected attack's.
`test/test_graph.py` runs a covert attack with sensor noise, saturation and delay through the
real graph and equals `simulate` bit for bit.

"""

FOOTER = """
**Reading.** On the linear plant, with a disturbance that does not depend on the state (none,
sine) and with additive sensor noise, the controller sees nothing (10⁻¹⁴ m: rounding) while the
cart ends metres away from where it should be: a 5 N bias against the cart's viscous friction
(44.84 N s/m) drives it at ≈ 0.11 m/s for 40 s (4.4 m), and no controller that only reads y_c
can react, because y_c is the attack-free measurement. The same attacks without the correction
show 0.05-0.6 m on x. The nonlinear plant leaves a residue of 4·10⁻⁴ m (bias) to 1.5·10⁻² m (sine
20 N) with the paper's gains and 10⁻⁶-2·10⁻⁴ m with the designed gains, against drifts of
0.4-4.4 m. Where the disturbance depends on the state (the paper's), the plant differs from the
nominal model, the encoder quantizes or the actuator clips, the residue is the size of those
effects: up to 0.27 m with the paper's gains and disturbance (whose e_1-dependence the attack
moves); with a 10 N force limit the correction can even show more than the uncorrected attack
(0.094 m against 0.038 m, designed gains, bias), because the attacker's model integrates a σ the
actuator did not deliver. The attack is covert only as far as the attacker's model of the loop
is right.
"""


if __name__ == '__main__':
    raise SystemExit(main())
