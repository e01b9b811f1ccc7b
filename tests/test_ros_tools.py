"""The ros2 CLI's verbs against a real node spun in this process: node and topic lists,
echo, hz, and parameters read, set (an integer taken as a double; a refusal with the node's
reason), dumped as a file; and the commands' ros2 shapes."""
from __future__ import annotations

import itertools

import pytest
import yaml

from ehs_app import ros_tools
from ehs_app.cli import main
from ehs_common.ros_shell import SpinThread
from ehs_controller.controller_node import ControllerNode


@pytest.fixture
def controller(ros):
    node = ControllerNode(namespace='/tools')
    spinner = SpinThread(node)
    yield node
    spinner.stop()
    node.destroy_node()


def test_lists_echo_and_rate(controller: ControllerNode) -> None:
    assert '/tools/controller' in ros_tools.node_list()
    topics = dict(ros_tools.topic_list())
    assert topics['/tools/ehs/valve_command'] == 'ehs_interfaces/msg/ValveCommand'
    got: list = []
    # The node's diagnostics: once a second.
    assert ros_tools.topic_echo('/tools/diagnostics', 1, got.append, timeout_s=10.0) == 1
    text = ros_tools.message_to_yaml(got[0])
    assert yaml.safe_load(text)['status'][0]['name'].endswith('controller')
    # Each arrival stamped by a clock that ticks 0.5 s per message: the rate is the count's,
    # not the machine's (a loaded machine delays a diagnostics message by 100 ms and more).
    ticks = itertools.count(0.0, 0.5)
    hz, n = ros_tools.topic_hz('/tools/diagnostics', window=2, timeout_s=10.0,
                               clock=ticks.__next__)
    assert n >= 3 and hz == 2.0
    with pytest.raises(ros_tools.ToolError, match='is not published'):
        ros_tools.topic_echo('/tools/nothing', 1, got.append, timeout_s=0.5)


def test_parameters_get_set_dump(controller: ControllerNode,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert 'k1' in ros_tools.param_list('/tools/controller')
    assert ros_tools.param_get('/tools/controller', ['k1']) == {'k1': 2000.0}
    # `ros2 param set /tools/controller k1 3000` sends an integer: taken as 3000.0.
    assert main(['param', 'set', '/tools/controller', 'k1', '3000']) == 0
    assert 'Set parameter successful' in capsys.readouterr().out
    assert controller.step.law.gains.k1 == 3000.0
    assert main(['param', 'set', '/tools/controller', 'k1', '-5']) == 1
    err = capsys.readouterr().err
    assert 'refused k1' in err and 'out of range' in err and 'DOUBLE' not in err
    assert controller.step.law.gains.k1 == 3000.0
    dumped = yaml.safe_load(ros_tools.param_dump('/tools/controller'))
    assert dumped['/tools/controller']['ros__parameters']['k1'] == 3000.0
    assert main(['param', 'get', '/tools/controller', 'k2']) == 0
    assert capsys.readouterr().out.strip() == 'float value is: 500.0'
    with pytest.raises(ros_tools.ToolError, match='has no parameter k9'):
        ros_tools.param_get('/tools/controller', ['k9'])
    with pytest.raises(ros_tools.ToolError, match='is not running'):
        ros_tools.param_list('/tools/nobody', timeout_s=0.5)


@pytest.mark.parametrize('text, value', [('3000', 3000), ('3000.0', 3000.0), ('true', True),
                                         ('step:1000', 'step:1000'), ('[1, 2]', [1, 2]),
                                         ('a: b', 'a: b')])
def test_values_parse_as_ros2_param_set_reads_them(text: str, value: object) -> None:
    got = ros_tools.parse_value(text)
    assert got == value and type(got) is type(value)


def test_services_listed_and_called(controller: ControllerNode,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    """ros2 service list / call shapes: the type looked up when left out, an integer taken
    for a double field, an unknown field refused by name."""
    services = dict(ros_tools.service_list())
    assert services['/tools/ehs/controller/reset'] == 'ehs_interfaces/srv/Reset'
    assert not any('parameter' in s for s in services)
    assert any('parameter' in s for s, _ in ros_tools.service_list(include_hidden=True))
    # Its links are not matched (no observer here): refused as not ready, with the reason.
    res = ros_tools.service_call('/tools/ehs/controller/reset', '', {'initial_force_n': 0})
    assert res.not_ready and not res.success and 'waiting for' in res.message
    assert main(['service', 'call', '/tools/ehs/controller/reset', 'ehs_interfaces/srv/Reset',
                 '{initial_force_n: nan}']) == 0
    out = capsys.readouterr().out
    assert 'response:' in out and 'initial force must be finite' in out
    with pytest.raises(ros_tools.ToolError, match="no field 'force'.*initial_force_n"):
        ros_tools.service_call('/tools/ehs/controller/reset', '', {'force': 1.0})
    with pytest.raises(ros_tools.ToolError, match="initial_force_n takes a number, got 'a'"):
        ros_tools.service_call('/tools/ehs/controller/reset', '', {'initial_force_n': 'a'})
    with pytest.raises(ros_tools.ToolError, match='expect_recorder takes true or false'):
        ros_tools.service_call('/tools/ehs/controller/reset', '', {'expect_recorder': 2})
    with pytest.raises(ros_tools.ToolError, match='is not offered'):
        ros_tools.service_call('/tools/nothing', '', {}, timeout_s=0.5)


def test_param_load_is_all_or_nothing(controller: ControllerNode, tmp_path) -> None:
    good = tmp_path / 'gains.yaml'
    good.write_text('/**/controller:\n  ros__parameters:\n    k1: 2500\n    k2: 400\n'
                    '/**/observer:\n  ros__parameters:\n    mode: kalman\n')
    assert ros_tools.param_load('/tools/controller', str(good)) == ['k1', 'k2']
    assert (controller.step.law.gains.k1, controller.step.law.gains.k2) == (2500.0, 400.0)
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**/controller:\n  ros__parameters:\n    k1: 900\n    k3: -1.0\n')
    with pytest.raises(ros_tools.ToolError, match='refused'):
        ros_tools.param_load('/tools/controller', str(bad))
    assert controller.step.law.gains.k1 == 2500.0  # nothing of the refused file applied


def test_diagnostics_view(controller: ControllerNode, capsys: pytest.CaptureFixture[str]) -> None:
    statuses = ros_tools.diagnostics_snapshot(1.5)
    assert '/tools/controller' in statuses
    assert main(['diagnostics', '--once', '--period', '1.5']) == 0
    out = capsys.readouterr().out
    assert '/tools/controller' in out and 'k1: ' in out


@pytest.mark.pure
def test_record_asks_again_while_the_recorder_is_not_ready(tmp_path, monkeypatch,
                                                           capsys) -> None:
    """A recorder whose topics have not matched yet answers not_ready: `record` asks again
    (a loaded machine's discovery took seconds), and stops at a refusal of another kind."""
    import argparse
    import types

    from ehs_app.cli import ros
    calls: list[str] = []

    def tools(answers: list[types.SimpleNamespace]) -> types.SimpleNamespace:
        def service_call(name: str, _type: str, _values: dict) -> types.SimpleNamespace:
            calls.append(name.rpartition('/')[2])
            if name.endswith('/stop'):
                return types.SimpleNamespace(message='closed', topics=['a'], counts=[3])
            return answers.pop(0)
        return types.SimpleNamespace(topic_list=lambda: [], service_call=service_call,
                                     ToolError=ros_tools.ToolError)
    monkeypatch.setattr('time.sleep', lambda _s: None)
    record = ros.cmd_record.__wrapped__  # the body, with these tools instead of rclpy's
    a = argparse.Namespace(namespace='/x', output=str(tmp_path / 'bag'), duration=1e-9)
    waiting = types.SimpleNamespace(success=False, not_ready=True, message='waiting for ...')
    ok = types.SimpleNamespace(success=True, not_ready=False, message='recording')
    record(tools([waiting, waiting, ok]), a)
    assert calls == ['start', 'start', 'start', 'stop'] and 'closed' in capsys.readouterr().out
    calls.clear()
    refused = types.SimpleNamespace(success=False, not_ready=False, message='bag_path is empty')
    with pytest.raises(ros_tools.ToolError, match='bag_path is empty'):
        record(tools([refused]), a)
    assert calls == ['start']
