"""Variants of an experiment that the analysis compares a run with."""

from __future__ import annotations

from dataclasses import replace

from cartpend_ros.core.params import Experiment

__all__ = ['attack_free']


def attack_free(exp: Experiment) -> Experiment:
    """The same experiment with ``fdi_attacker.attack.type: none`` and no sensor attack:
    everything else unchanged (the same e(0), uncertainties, gains, seed and noise), so that
    the difference is the attack's effect."""
    atk = replace(exp.fdi_attacker.attack, type='none')
    sens = replace(exp.fdi_attacker.sensor_attack, type='none')
    return replace(exp, fdi_attacker=replace(exp.fdi_attacker, attack=atk, sensor_attack=sens))
