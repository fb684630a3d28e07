"""The shared parameter helpers (rwbike_msgs_py.params), on a real rclpy node in-process."""

import math

import pytest
import rclpy
import yaml
from ament_index_python.packages import get_package_share_directory
from rclpy.parameter import Parameter

from rwbike_control.controller_node import ControllerNode
from rwbike_imu.filter_node import FilterNode
from rwbike_msgs_py import params
from rwbike_msgs_py.params import ParameterRule
from rwbike_plant.sim_node import PlantNode


@pytest.mark.parametrize('rule, value, reason', [
    (ParameterRule('gain', 0.5, 'g', range=(0.0, 1.0)), 1.5, 'gain: 1.5 is outside [0, 1]'),
    (ParameterRule('gain', 0.5, 'g', range=(0.0, 1.0), min_exclusive=True), 0.0,
     'gain: 0.0 is outside (0, 1]'),
    (ParameterRule('step_s', 0.1, 's', range=(0.0, None), min_exclusive=True), -1.0,
     'step_s: -1.0 is outside (0, inf)'),
    (ParameterRule('x', 0.5, 'x'), math.nan, 'x: nan is not a finite number'),
    (ParameterRule('x', 0.5, 'x', range=(0.0, None)), math.inf,
     'x: inf is not a finite number'),
    (ParameterRule('n', 3, 'n', range=(1, 10)), 0, 'n: 0 is outside [1, 10]'),
    (ParameterRule('mode', 'a', 'm', choices=('a', 'b')), 'c',
     "mode: 'c' is not allowed; choose one of 'a', 'b'"),
    (ParameterRule('gains', [1.0, 2.0], 'k', range=(0.0, 5.0)), [1.0, 7.0],
     'gains: 7.0 is outside [0, 5]'),
    (ParameterRule('odd', 3, 'o', check=lambda v: None if v % 2 else 'must be odd'), 4,
     'odd: 4: must be odd'),
])
def test_rule_problems_name_the_value_and_what_is_allowed(rule, value, reason):
    assert rule.problem(value) == reason
    assert rule.problem(rule.default) is None


def test_rule_checks_its_own_definition():
    with pytest.raises(ValueError, match='empty list'):
        ParameterRule('names', [], 'n')
    with pytest.raises(ValueError, match="default 'c' is not one of"):
        ParameterRule('mode', 'c', 'm', choices=('a', 'b'))


def test_descriptor_carries_description_range_and_read_only():
    d = ParameterRule('rate_hz', 100.0, 'Rate (Hz)', range=(0.0, 1000.0), min_exclusive=True,
                      read_only=True).descriptor()
    assert d.description == 'Rate (Hz)' and d.read_only
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == \
        (0.0, 1000.0)
    assert d.additional_constraints == 'in (0, 1000]; read-only at run time'
    d = ParameterRule('seed', 0, 'Seed', range=(0, None)).descriptor()
    assert d.integer_range[0].from_value == 0 and d.integer_range[0].to_value == 2 ** 63 - 1


@pytest.fixture
def node():
    import rclpy
    from rclpy.node import Node
    context = rclpy.context.Context()
    rclpy.init(context=context)
    n = Node('params_probe', context=context, parameter_overrides=[
        Parameter('rate_hz', value=50.0), Parameter('bad_rate_hz', value=-1.0),
        Parameter('int_given', value=3)])
    try:
        yield n
    finally:
        n.destroy_node()
        rclpy.try_shutdown(context=context)


def test_declare_returns_the_start_up_value_and_refuses_a_bad_one(node):
    assert params.declare(node, 'rate_hz', 100.0, 'Rate (Hz)', range=(0.0, None),
                          min_exclusive=True) == 50.0
    assert params.declare(node, 'gain', 0.5, 'Gain', range=(0.0, 1.0)) == 0.5
    with pytest.raises(ValueError, match='bad_rate_hz refused at start-up.*-1.0'):
        params.declare(node, 'bad_rate_hz', 10.0, 'Rate (Hz)', range=(0.0, None))
    with pytest.raises(ValueError, match='int_given refused at start-up: it takes a value of '
                                         'the type of 3.0'):
        params.declare(node, 'int_given', 3.0, 'A double')
    assert params.rules(node).names == ('rate_hz', 'gain')


def test_validator_refuses_with_a_reason_and_has_no_side_effects(node):
    r = params.rules(node)
    r.declare('lo', 1.0, 'Low')
    r.declare('hi', 2.0, 'High')
    r.declare('mode', 'a', 'Mode', choices=('a', 'b'), read_only=True)
    r.add_check(lambda v: None if v['lo'] <= v['hi'] else f'lo ({v["lo"]}) must be <= hi')
    applied = []
    node.add_post_set_parameters_callback(lambda ps: applied.extend(params.changed(ps)))

    result = node.set_parameters([Parameter('lo', value=3.0)])[0]
    assert not result.successful and result.reason == 'lo (3.0) must be <= hi'
    assert node.get_parameter('lo').value == 1.0 and applied == []
    result = node.set_parameters_atomically([Parameter('lo', value=3.0),
                                             Parameter('hi', value=4.0)])
    assert result.successful and applied == ['lo', 'hi']
    result = node.set_parameters([Parameter('lo', value=math.nan)])[0]
    assert not result.successful and 'lo: nan is not a finite number' in result.reason
    result = node.set_parameters([Parameter('mode', value='b')])[0]
    assert not result.successful and 'read-only' in result.reason
    assert r.values() == {'lo': 3.0, 'hi': 4.0, 'mode': 'a'}


#: Values the loop's params files set differently from the node's own default (they may tune;
#: today they only restate). {file: {parameter: value}}
TUNED: dict = {'plant.yaml': {}, 'imu_filter.yaml': {}, 'controller.yaml': {}}


@pytest.mark.parametrize('file_name', sorted(TUNED))
def test_params_files_only_restate_or_tune_the_node_defaults(file_name):
    # The nodes' own defaults are a working system: a params file names only parameters the
    # node declares, with the same type, and holds its default unless listed in TUNED.
    node_class = {'plant.yaml': PlantNode, 'imu_filter.yaml': FilterNode,
                  'controller.yaml': ControllerNode}[file_name]
    path = f'{get_package_share_directory("rwbike_bringup")}/config/{file_name}'
    with open(path) as f:
        values = yaml.safe_load(f)['/**']['ros__parameters']
    context = rclpy.context.Context()
    rclpy.init(context=context)  # no arguments: the node's own defaults
    node = node_class(context=context)
    try:
        declared = set(params.rules(node).names)
        assert set(values) <= declared, sorted(set(values) - declared)
        if file_name == 'controller.yaml':   # it lists every parameter of the node
            assert set(values) == declared, sorted(declared - set(values))
        defaults = {n: node.get_parameter(n).value for n in values}
        assert {n: type(v) for n, v in values.items()} == {
            n: type(v) for n, v in defaults.items()}
        assert {n: v for n, v in values.items() if n not in TUNED[file_name]} == {
            n: v for n, v in defaults.items() if n not in TUNED[file_name]}
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
