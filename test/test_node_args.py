"""A node's experiment from its ROS arguments (experiment/args.py) and what the nodes announce
(nodes/announce.py): -p applied and checked like the file, params files in ROS order, shared
values compared, the recorded experiment. No ROS processes: these are the functions the nodes
call; test_hand_run.py runs them through real processes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cartpend_ros.core.errors import ConfigError
from cartpend_ros.core.topology import Graph
from cartpend_ros.experiment import experiment_from_ros_args, load_experiment, node_parameters
from cartpend_ros.graph.processes import write_runtime_params
from cartpend_ros.nodes.announce import (
    REFUSAL,
    announcement,
    disagreement_error,
    disagreements,
    parse_announcement,
    recorded_experiment,
)

ROOT = Path(__file__).resolve().parents[1]
PAPER = str(ROOT / 'config' / 'paper.yaml')


def args(*ros: str) -> list[str]:
    return ['node', '--ros-args', '--params-file', PAPER, *ros]


def test_a_bare_p_beats_the_files_node_section() -> None:
    # config/paper.yaml has a recorder section; rcl alone would keep its output
    exp = experiment_from_ros_args('recorder', args('-p', 'output:=DIR', '-p',
                                                    'chunk_size:=8192'))
    assert exp.recorder.output == 'DIR'
    assert exp.recorder.chunk_size == 8192


def test_shared_and_node_prefixed_values_apply_other_nodes_values_do_not() -> None:
    exp = experiment_from_ros_args('plant', args('-p', 'duration:=2.0', '-p',
                                                 'plant:model:=linear', '-p',
                                                 'recorder:output:=elsewhere'))
    assert exp.duration == 2.0
    assert exp.n_steps() == 2000
    assert exp.plant.model == 'linear'
    assert exp.recorder.output == load_experiment(PAPER).recorder.output
    # the later of two -p wins, and --param is -p
    exp = experiment_from_ros_args('plant', args('-p', 'duration:=2.0', '--param',
                                                 'duration:=3.0'))
    assert exp.duration == 3.0


def test_params_files_apply_in_ros_order(tmp_path: Path) -> None:
    short = tmp_path / 'short.yaml'
    short.write_text("/**:\n  ros__parameters:\n    duration: 4.0\n"
                     "plant:\n  ros__parameters:\n    model: linear\n")
    exp = experiment_from_ros_args('plant', args('--params-file', str(short)))
    assert (exp.duration, exp.plant.model) == (4.0, 'linear')
    assert exp.name == 'short'  # the last file's stem
    # the paper file after the short one: its values win again
    argv = ['plant', '--ros-args', '--params-file', str(short), '--params-file', PAPER]
    exp = experiment_from_ros_args('plant', argv)
    assert (exp.duration, exp.plant.model) == (60.0, load_experiment(PAPER).plant.model)
    # and -p beats both, wherever it is written
    argv = ['plant', '--ros-args', '-p', 'duration:=5.0', '--params-file', str(short)]
    assert experiment_from_ros_args('plant', argv).duration == 5.0


def test_only_ros_args_sections_count() -> None:
    argv = ['node', '-p', 'duration:=9.0', '--ros-args', '--params-file', PAPER, '--',
            '-p', 'duration:=8.0']
    assert experiment_from_ros_args('plant', argv).duration == 60.0


def test_the_runtime_file_gives_the_recorder_its_output(tmp_path: Path) -> None:
    runtime = write_runtime_params(tmp_path / 'graph_params.yaml', {
        '/**': {'graph.attacker': False, 'graph.run_id': 7, 'graph.name': 'x'},
        'recorder': {'output': 'run #1/bag'}})
    argv = [*args(), '--params-file', str(runtime)]
    exp = experiment_from_ros_args('recorder', argv, runtime_files=[str(runtime)],
                                   name='x')
    assert exp.recorder.output == 'run #1/bag'
    assert exp.name == 'x'


@pytest.mark.parametrize(('node', 'param', 'message'), [
    ('plant', 'model:=bogus', "plant.model: expected one of 'linear', 'nonlinear', got "
                              "'bogus' (-p model:=bogus)"),
    ('recorder', 'chunk_size:=1', 'recorder.chunk_size: expected an integer in [4096, '),
    ('plant', 'duration:=60', 'duration: expected a double, got the integer 60: write 60.0'),
    ('recorder', 'outptu:=x', "-p outptu:=x: unknown parameter 'outptu' of node recorder — "
                              "did you mean 'output'?"),
    ('plant', 'output:=x', "-p output:=x: 'output' is a parameter of recorder, not of plant"),
    ('plant', 'dt:=1e-3', "'1e-3' is read differently by rcl (the double 0.001) and PyYAML"),
    ('ismc_controller', 'C:=[1.0, 2.0]', 'ismc_controller.C'),
])
def test_a_bad_p_value_is_refused_like_the_same_value_in_the_file(node: str, param: str,
                                                                    message: str) -> None:
    with pytest.raises(ConfigError) as err:
        experiment_from_ros_args(node, args('-p', param))
    text = str(err.value)
    assert message in text
    assert '\n' not in text


def test_runtime_and_rclpy_parameters_are_not_the_experiments() -> None:
    exp = experiment_from_ros_args('plant', args('-p', 'graph.attacker:=false', '-p',
                                                 'use_sim_time:=true', '-p',
                                                 'qos_overrides./x.reliability:=reliable'))
    assert exp == load_experiment(PAPER)


# -- announcements -------------------------------------------------------------------------------
def test_an_announcement_round_trips_the_values_a_node_runs() -> None:
    exp = experiment_from_ros_args('ismc_controller', args('-p', 'c2:=2.5'))
    token, values = parse_announcement(announcement('ismc_controller 7', 'ismc_controller',
                                                    exp))
    assert token == 'ismc_controller 7'
    assert values == json.loads(json.dumps(node_parameters(exp, 'ismc_controller')))
    assert values is not None and values['c2'] == 2.5
    token, _ = parse_announcement(announcement('plant', 'plant', exp, refusal=True))
    assert token == f'{REFUSAL}plant'


@pytest.mark.parametrize('text', ['plant', 'plant\n', 'plant\n[1, 2]', 'plant\n{', 'plant\n' +
                                  '[' * 100_000, 'plant\n"x"'])
def test_a_message_without_values_is_a_bare_token(text: str) -> None:
    assert parse_announcement(text) == ('plant', None)


def test_disagreeing_shared_values_are_named_with_their_nodes() -> None:
    plant = experiment_from_ros_args('plant', args('-p', 'duration:=2.0'))
    ctl = experiment_from_ros_args('ismc_controller', args('-p', 'seed:=3'))
    announced = {'ismc_controller': node_parameters(ctl, 'ismc_controller')}
    assert disagreements('plant', plant, announced) == [
        'duration: plant 2.0, ismc_controller 60.0', 'seed: plant 0, ismc_controller 3']
    error = disagreement_error('plant', plant, announced)
    assert error.startswith('the nodes were given different shared values, refusing to start')
    assert '\n' not in error
    # node sections may differ: only shared values must agree
    ctl = experiment_from_ros_args('ismc_controller', args('-p', 'duration:=2.0', '-p',
                                                           'c2:=9.0'))
    assert disagreement_error('plant', plant,
                              {'ismc_controller': node_parameters(ctl, 'ismc_controller')}) == ''


def test_the_recorded_experiment_is_what_each_node_ran() -> None:
    rec = experiment_from_ros_args('recorder', args('-p', 'output:=b'))
    ctl = experiment_from_ros_args('ismc_controller', args('-p', 'c2:=2.5'))
    announced = {'ismc_controller': node_parameters(ctl, 'ismc_controller')}
    got = recorded_experiment(rec, announced, Graph.of(supervised=False))
    assert got.ismc_controller.c2 == 2.5
    assert got.recorder.output == 'b'
    assert got.fdi_attacker.attack == rec.fdi_attacker.attack
    # no attacker in the graph: no attack acted
    got = recorded_experiment(rec, announced, Graph.of(attacker=False, supervised=False))
    assert got.fdi_attacker.attack.type == 'none'
    assert got.ismc_controller.c2 == 2.5


def test_the_recorded_experiment_says_whether_the_detector_ran() -> None:
    rec = experiment_from_ros_args('recorder', args())
    det = experiment_from_ros_args('attack_detector', args('-p', 'window:=9'))
    assert det.attack_detector.window == 9 and rec.attack_detector.window == 50
    announced = {'attack_detector': node_parameters(det, 'attack_detector')}
    got = recorded_experiment(rec, announced, Graph.of(supervised=False))
    assert got.attack_detector.window == 9 and got.attack_detector.enabled
    # no detector in the graph (cartpend run --no-detector): recorded as disabled
    got = recorded_experiment(rec, {}, Graph.of(supervised=False, detector=False))
    assert got.attack_detector.enabled is False
    with pytest.raises(ConfigError, match=r'attack_detector\.window: expected an integer'):
        experiment_from_ros_args('attack_detector', args('-p', 'window:=0'))
