"""Options of the CLI that no test passes on a command line, each with the reason; the test
tests/test_cli_options.py fails on an option that is neither tested nor listed here, and on an
entry here that has become tested or no longer exists."""
from __future__ import annotations

_NS = ('sets the namespace of the graph the command starts; every graph test gives its own '
       'namespace through the library (start_graph), which the CLI only forwards')
_ROS = ('a thin printer over ehs_app.ros_tools, whose functions tests/test_ros_tools.py runs '
        'against live nodes; the command line itself needs a running graph of its own')

UNTESTED: dict[tuple[str, str], str] = {
    ('episode', '--namespace'): _NS,
    ('excite', '--namespace'): _NS,
    ('commission', '--namespace'): _NS,
    ('view', '--namespace'): _NS,
    ('up', '--idle'): 'up runs until Ctrl-C, which a test could only kill; the flag only skips '
                      "up's first episode",
    ('up', '--compensate'): 'up runs until Ctrl-C; the flag is the episode options\' '
                            '(episode_spec), which test_an_eso_episode_states_its_compensation_'
                            'in_its_bag passes to episode',
    ('up', '--view'): 'the live view is tested through its library (LiveView) in '
                      'tests/test_live_view.py; up --view only starts the two together',
    ('view', '--port'): 'tests/test_live_view.py starts LiveView on a free port (port=0); the '
                        'flag only forwards the number',
    ('view', '--host'): 'binds the server to another interface: tests stay on loopback, and '
                        'loopback is the default this flag would change',
    ('view', '--every'): 'decimation of the served topics: LiveView(every=...) is refused at 0 in '
                         'tests/test_live_view.py; the flag only forwards it',
    ('view', '--all-topics'): 'serves the state and ground truth as well: '
                              'LiveView(all_topics=True) in tests/test_live_view.py',
    ('view', '--session'): 'follows a tuning session: LiveView(session=...) in '
                           'tests/test_live_view.py',
    ('view', '--write-layout'): 'writes the Foxglove layout file and exits; the layout '
                                'generator is walked in tests/test_live_view.py',
    ('tune', '--vary-intervals'): "reads an identified model's intervals: the draws within them "
                                  'are tested in tests/test_robust.py through the library',
    ('replay', '--topics'): 'BagPlayer(topics=[...]) in tests/test_replay.py; the flag splits a '
                            'comma list into it',
    ('replay', '--start'): 'not run: BagPlayer(start_s=...) skips the first seconds; the next '
                           'test to write for replay',
    ('replay', '--loop'): 'plays forever until Ctrl-C: not a command a test can wait for',
    ('reproduce', '--graph'): 'tunes over the graph: about 15 minutes a mode, beyond the '
                              'suite\'s budget; the graph evaluator is tested in test_tuning.py',
    ('reproduce', '--profile'): 'the rig profile runs 9 s episodes on the rig plant: minutes '
                                'even at two iterations; the paper profile runs end to end',
    ('reproduce', '--docs'): 'copies the written reports to a second directory; the reports '
                             'themselves are checked end to end',
    ('reestimate', '--set'): 'reestimate() takes NAME:=VALUE settings in '
                             'tests/test_replay.py; the flag only collects them',
    ('reestimate', '--after'): 'not run: the comparison window of reestimate(), which the flag '
                               'only forwards',
    ('excite', '--no-rehearsal'): 'skips the twin rehearsal before a rig excitation; on the '
                                  'simulated rig the rehearsal is what the tests check',
    ('identify', '--max-std'): 'not run: refuses a fit whose relative std is above a bound, a '
                               'check after the fit, which costs tens of seconds',
    ('identify', '--figure'): 'the figure path; identify writes its figure beside --out by '
                              'default, which tests/test_cli.py checks',
    ('commission', '--excitation'): 'commissioning runs with its default excitation in '
                                    'tests/test_commission.py; another one is only a '
                                    'different reference string',
    ('commission', '--excitation-duration'): 'as --excitation: a different length of the '
                                             'same excitation',
    ('commission', '--structure'): 'not run: the model structure commissioning identifies; '
                                   'each structure costs a commissioning run',
    ('node list', ''): _ROS,
    ('topic list', '--show-types'): _ROS,
    ('topic echo', '--once'): _ROS,
    ('topic echo', '--count'): _ROS,
    ('topic echo', '--timeout'): _ROS,
    ('topic hz', '--window'): _ROS,
    ('topic hz', '--timeout'): _ROS,
    ('param list', ''): _ROS,
    ('param dump', ''): _ROS,
    ('param load', ''): _ROS,
    ('service list', '--show-types'): _ROS,
    ('service list', '--all'): _ROS,
    ('service call', '--timeout'): _ROS,
    ('diagnostics', '--verbose'): _ROS,
    ('record', '--output'): 'the recorder node is started by every graph test; ./ehs record '
                            'only starts it on its own until Ctrl-C',
}
