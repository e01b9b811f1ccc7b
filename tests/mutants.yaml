# Mutants: one-line breaks a reviewer would try, and the tests that must fail on each.
# ./ehs bench mutants applies each in a scratch copy (never the working tree);
# tests/test_mutant_catalogue.py checks every line before is still in its file.
- name: log-line-two-writes
  area: session log
  file: ehs_pso_tuner/ehs_pso_tuner/session_log.py
  before: '        if os.write(self._fd, line) != len(line):  # a regular file takes it whole, or fails'
  after: '        if os.write(self._fd, line[:9]) + os.write(self._fd, line[9:]) != len(line):  # a regular
    file takes it whole, or fails'
  effect: a SIGKILL between the two writes leaves a torn evaluation line
  tests:
  - tests/test_tuning.py::test_each_log_line_is_one_write_call
- name: replay-rate-ignored
  area: replay
  file: ehs_app/ehs_app/replay.py
  before: '        due = wall0 + (ts - t_bag0) * 1e-9 / rate'
  after: '        due = wall0 + (ts - t_bag0) * 1e-9'
  effect: replay --rate 2 plays at the recorded pace
  tests:
  - tests/test_replay.py::test_replay_publishes_each_message_at_its_log_time_over_the_rate
- name: replay-every-other-early
  area: replay
  file: ehs_app/ehs_app/replay.py
  before: '        due = wall0 + (ts - t_bag0) * 1e-9 / rate'
  after: '        due = wall0 + (ts - t_bag0) * 1e-9 / rate - (0.005 if ts // 1_000_000 % 2 else 0.0)'
  effect: the messages of every other millisecond are published 5 ms before their time
  tests:
  - tests/test_replay.py::test_replay_publishes_each_message_at_its_log_time_over_the_rate
- name: valve-lag-corner-10x
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/dynamics.py
  before: '    c[_WV] = 2.0 * math.pi * s.valve_bandwidth_hz'
  after: '    c[_WV] = 2.0 * math.pi * s.valve_bandwidth_hz * 10.0'
  effect: the valve lag is ten times faster than its stated corner frequency
  tests:
  - tests/test_plant_dynamics.py::test_valve_lag_is_the_first_order_step_response_of_its_corner
- name: observer-ignores-file-physics
  area: parameter files
  file: ehs_episodes/ehs_episodes/node_parameters.py
  before: '            observer_plant=record_for(PlantParameters(), obs, node=topics.OBSERVER_NODE),'
  after: '            observer_plant=PlantParameters(),'
  effect: the observer keeps Table 1 whatever the parameter file says
  tests:
  - tests/test_parameter_files.py::test_numbers_nesting_and_later_sections_as_rcl_reads_them
  - tests/test_cli.py::test_the_twin_loads_the_parameter_file_the_graph_would
- name: controller-ignores-file-physics
  area: parameter files
  file: ehs_episodes/ehs_episodes/node_parameters.py
  before: '            controller_plant=record_for(PlantParameters(), ctl, node=topics.CONTROLLER_NODE),'
  after: '            controller_plant=PlantParameters(),'
  effect: the controller's model keeps Table 1 whatever the parameter file says
  tests:
  - tests/test_parameter_files.py::test_numbers_nesting_and_later_sections_as_rcl_reads_them
- name: itae-without-time-weight
  area: metrics
  file: ehs_common/ehs_common/metrics.py
  before: '    itae = float(np.trapezoid(t * ae, t))'
  after: '    itae = float(np.trapezoid(ae, t))'
  effect: 'ITAE is the IAE: late errors weigh no more than early ones'
  tests:
  - tests/test_core.py
- name: iae-signed-error
  area: metrics
  file: ehs_common/ehs_common/metrics.py
  before: '    iae = float(np.trapezoid(ae, t))'
  after: '    iae = float(np.trapezoid(e, t))'
  effect: 'IAE integrates the signed error: overshoot cancels the rise'
  tests:
  - tests/test_core.py::test_iae_and_itae_count_errors_of_either_sign
- name: rise-10-to-80
  area: metrics
  file: ehs_common/ehs_common/metrics.py
  before: '        hit90 = np.flatnonzero(ys >= 0.9)'
  after: '        hit90 = np.flatnonzero(ys >= 0.8)'
  effect: rise time measured 10-80 % instead of 10-90 %
  tests:
  - tests/test_core.py::test_rise_time_and_overshoot_of_a_known_response
- name: overshoot-not-percent
  area: metrics
  file: ehs_common/ehs_common/metrics.py
  before: '        over = float(max(0.0, (ys.max() - 1.0) * 100.0))'
  after: '        over = float(max(0.0, (ys.max() - 1.0)))'
  effect: overshoot printed as a fraction, labelled %
  tests:
  - tests/test_core.py::test_rise_time_and_overshoot_of_a_known_response
- name: sse-sign-flipped
  area: metrics
  file: ehs_common/ehs_common/metrics.py
  before: '        sse = float(np.mean(e[i1 - tail:i1]))'
  after: '        sse = float(-np.mean(e[i1 - tail:i1]))'
  effect: steady-state error with the wrong sign (y - r)
  tests:
  - tests/test_core.py
- name: sine-rate-sign
  area: reference
  file: ehs_controller/ehs_controller/reference.py
  before: '            return Reference(mean + amp * s, amp * w * c, -amp * w * w * s, -amp * w ** 3 *
    c)'
  after: '            return Reference(mean + amp * s, -amp * w * c, -amp * w * w * s, -amp * w ** 3 *
    c)'
  effect: the sine's feed-forward rate has the wrong sign
  tests:
  - tests/test_core.py::test_reference_derivatives_are_consistent
- name: step-time-ignored
  area: reference
  file: ehs_controller/ehs_controller/reference.py
  before: '            return Reference(v[1] if t >= v[2] else v[0])'
  after: '            return Reference(v[1] if t >= 0.0 else v[0])'
  effect: step:F0:F1:T steps at t = 0, not at T
  tests:
  - tests/test_core.py::test_square_and_step_references
- name: square-duty-75
  area: reference
  file: ehs_controller/ehs_controller/reference.py
  before: '            return Reference(high if (t * hz) % 1.0 < 0.5 else low)'
  after: '            return Reference(high if (t * hz) % 1.0 < 0.75 else low)'
  effect: the square wave is high for three quarters of its period
  tests:
  - tests/test_core.py::test_square_and_step_references
- name: chirp-jerk-term
  area: reference
  file: ehs_controller/ehs_controller/reference.py
  before: '                     amp * (-w ** 3 * c - 3.0 * w * dw * s))'
  after: '                     amp * (-w ** 3 * c - w * dw * s))'
  effect: the chirp's third derivative drops a term of its product rule
  tests:
  - tests/test_core.py::test_reference_derivatives_are_consistent
- name: law-virtual-control-sign
  area: law
  file: ehs_controller/ehs_controller/backstepping.py
  before: '    x2d = rd - k1 * e1'
  after: '    x2d = rd + k1 * e1'
  effect: the first backstepping step is unstable
  tests:
  - tests/test_core.py::test_backstepping_error_dynamics_are_the_designed_cascade
- name: law-drops-k3-term
  area: law
  file: ehs_controller/ehs_controller/backstepping.py
  before: '    return float((phi1_of(m, x1) * x2 + x3d_dot - k3 * e3 - d) / phi2_of(m, x1))'
  after: '    return float((phi1_of(m, x1) * x2 + x3d_dot - d) / phi2_of(m, x1))'
  effect: k3 has no effect on the command
  tests:
  - tests/test_core.py::test_backstepping_error_dynamics_are_the_designed_cascade
- name: law-limit-asymmetric
  area: law
  file: ehs_controller/ehs_controller/backstepping.py
  before: '    if v < -limit_v:'
  after: '    if v < -2.0 * limit_v:'
  effect: negative commands are not limited to the valve rating
  tests:
  - tests/test_core.py
  - tests/test_hostile.py
- name: kalman-correction-dropped
  area: kalman
  file: ehs_observer/ehs_observer/kalman.py
  before: '    x[1] = p1 + gain[1] * nu'
  after: '    x[1] = p1'
  effect: the force-rate estimate runs open loop
  tests:
  - tests/test_kalman.py::test_each_update_is_the_discrete_kalman_predictor_corrector
- name: kalman-linearisation-b
  area: kalman
  file: ehs_observer/ehs_observer/kalman.py
  before: '    b = np.array([[0.0], [0.0], [m.phi2(x1op)]])'
  after: '    b = np.array([[0.0], [0.0], [2.0 * m.phi2(x1op)]])'
  effect: the observer's model has twice the valve's gain
  tests:
  - tests/test_kalman.py::test_table1_gives_the_papers_gain_with_its_linearisation
- name: kalman-divergence-never
  area: kalman
  file: ehs_observer/ehs_observer/kalman.py
  before: '    return misses + 1 if abs(innovation_n) > limit_n else 0'
  after: '    return misses + 1 if abs(innovation_n) > limit_n else misses'
  effect: innovations beyond the limit are counted over the whole episode, not in a row
  tests:
  - tests/test_kalman.py::test_divergence_needs_its_misses_in_a_row
- name: bdf2-coefficient
  area: measured
  file: ehs_observer/ehs_observer/differentiator.py
  before: '    d = (3.0 * value - 4.0 * state[0] + state[1]) * coeffs[3]'
  after: '    d = (2.0 * value - 4.0 * state[0] + state[1]) * coeffs[3]'
  effect: the force derivative is biased by the force itself
  tests:
  - tests/test_core.py::test_bdf2_differentiator_is_exact_for_quadratics
- name: x3-rod-area-sign
  area: measured
  file: ehs_observer/ehs_observer/measured.py
  before: '    return p1_pa * area_head_m2 - p2_pa * area_rod_m2'
  after: '    return p1_pa * area_head_m2 + p2_pa * area_rod_m2'
  effect: the measured x3 adds the rod-side force
  tests:
  - tests/test_core.py::test_measured_states_are_the_force_its_bdf2_rate_and_the_net_piston_force
- name: supervisor-force-limit-off
  area: supervisor
  file: ehs_rig/ehs_rig/safety.py
  before: '        elif abs(force_n) > lim.force_limit_n:'
  after: '        elif abs(force_n) > 2.0 * lim.force_limit_n:'
  effect: the force limit trips at twice its setting
  tests:
  - tests/test_safety.py::test_each_limit_latches_a_fault_and_zeroes_the_valve
- name: supervisor-fault-passes-command
  area: supervisor
  file: ehs_rig/ehs_rig/safety.py
  before: '            self.counts[''commands_zeroed''] += 1'
  after: '            self.counts[''commands_zeroed''] += 1; return voltage_v'
  effect: a latched fault no longer zeroes the valve
  tests:
  - tests/test_safety.py
  - tests/test_hostile.py
- name: watchdog-measurement-never
  area: watchdog
  file: ehs_rig/ehs_rig/safety.py
  before: '            if quiet_m > lim.measurement_timeout_periods * period:'
  after: '            if quiet_m > 1e9 + lim.measurement_timeout_periods * period:'
  effect: a silent sensor never trips the measurement watchdog
  tests:
  - tests/test_safety.py::test_watchdogs_trip_after_their_periods_only_when_armed
- name: watchdog-command-periods
  area: watchdog
  file: ehs_rig/ehs_rig/safety.py
  before: '            elif quiet_c > lim.command_timeout_periods * period:'
  after: '            elif quiet_c > (lim.command_timeout_periods + 5) * period:'
  effect: the command watchdog trips 5 periods late
  tests:
  - tests/test_safety.py::test_watchdogs_trip_after_their_periods_only_when_armed
- name: rate-window-one-sample
  area: supervisor
  file: ehs_rig/ehs_rig/safety.py
  before: '        self.window_samples = max(1, round(limits.force_rate_window_s / period_s))'
  after: '        self.window_samples = max(1, 1)'
  effect: the force-rate check over one sample trips on sensor noise
  tests:
  - tests/test_safety.py::test_the_force_rate_window_is_a_time_so_noise_alone_never_trips_it
- name: pso-social-term-pbest
  area: pso
  file: ehs_pso_tuner/ehs_pso_tuner/pso.py
  before: '        v = s.inertia * sw.v + s.c1 * r1 * (pbest - sw.x) + s.c2 * r2 * (sw.gbest_x - sw.x)'
  after: '        v = s.inertia * sw.v + s.c1 * r1 * (pbest - sw.x) + s.c2 * r2 * (pbest - sw.x)'
  effect: the swarm never pulls towards its global best
  tests:
  - tests/test_pso.py
- name: pso-walls-not-absorbing
  area: pso
  file: ehs_pso_tuner/ehs_pso_tuner/pso.py
  before: '        v[low | high] = 0.0'
  after: '        v[low | high] = -v[low | high]'
  effect: a particle that hits a wall bounces instead of stopping
  tests:
  - tests/test_pso.py::test_walls_absorb_and_velocity_clamp
- name: pso-pbest-on-equal
  area: pso
  file: ehs_pso_tuner/ehs_pso_tuner/pso.py
  before: '        better = f < sw.pbest_f'
  after: '        better = f > sw.pbest_f'
  effect: each particle remembers its worst position
  tests:
  - tests/test_pso.py
- name: pso-stall-never
  area: pso
  file: ehs_pso_tuner/ehs_pso_tuner/pso.py
  before: '            if old - new <= s.stall_tolerance * max(abs(old), 1e-300):'
  after: '            if old - new < s.stall_tolerance * max(abs(old), 1e-300):'
  effect: a swarm that has stopped improving at all is never stopped for stalling
  tests:
  - tests/test_pso.py::test_stall_stop
- name: bounded-best-not-kept
  area: optimizers
  file: ehs_pso_tuner/ehs_pso_tuner/optimizers.py
  before: '        if f[i] < self._best_f:'
  after: '        if True:'
  effect: CMA-ES and DE report the last population's best, not the best seen
  tests:
  - tests/test_optimizers.py::test_the_best_is_the_best_ever_told_and_the_unit_cube_spans_the_bounds
- name: unit-cube-map
  area: optimizers
  file: ehs_pso_tuner/ehs_pso_tuner/optimizers.py
  before: '        return np.asarray(np.clip(self.lo + u * (self.hi - self.lo), self.lo, self.hi))'
  after: '        return np.asarray(np.clip(self.lo + u * self.hi, self.lo, self.hi))'
  effect: CMA-ES and DE search beyond the upper bounds, clipped
  tests:
  - tests/test_optimizers.py::test_the_best_is_the_best_ever_told_and_the_unit_cube_spans_the_bounds
- name: cvar-best-first
  area: robust
  file: ehs_pso_tuner/ehs_pso_tuner/robust.py
  before: '        f = np.sort(np.asarray(scores, dtype=float))[::-1]  # worst first'
  after: '        f = np.sort(np.asarray(scores, dtype=float))  # worst first'
  effect: cvar averages the best scenarios instead of the worst
  tests:
  - tests/test_robust.py::test_the_rules
- name: cvar-count-floor
  area: robust
  file: ehs_pso_tuner/ehs_pso_tuner/robust.py
  before: '        k = max(1, math.ceil(self.alpha * len(f) - 1e-9))  # worst: the largest alone'
  after: '        k = max(1, math.floor(self.alpha * len(f) - 1e-9))  # worst: the largest alone'
  effect: cvar:0.3 of 5 scenarios averages one, not two
  tests:
  - tests/test_robust.py::test_the_rules
- name: check-ignores-gains
  area: score
  file: ehs_pso_tuner/ehs_pso_tuner/session_check.py
  before: '    if [float(g) for g in options.get(''gains'', [])] != [float(g) for g in e.gains]:'
  after: '    if [float(g) for g in options.get(''gains'', [])] == [float(g) for g in e.gains]:'
  effect: score accepts a bag recorded with other gains than logged
  tests:
  - tests/test_tuning.py::test_score_fails_on_every_tampering_naming_the_line
- name: check-ignores-session-bag-count
  area: score
  file: ehs_pso_tuner/ehs_pso_tuner/session_check.py
  before: '    if len(msgs) != len(entries):'
  after: '    if False:'
  effect: score accepts a session bag that lacks evaluations
  tests:
  - tests/test_tuning.py::test_score_fails_on_every_tampering_naming_the_line
- name: check-robust-fitness-loose
  area: score
  file: ehs_pso_tuner/ehs_pso_tuner/session_check.py
  before: '    if not math.isclose(f, e.fitness, rel_tol=1e-12, abs_tol=1e-12):'
  after: '    if not math.isclose(f, e.fitness, rel_tol=0.5, abs_tol=1e-12):'
  effect: score accepts a robust evaluation whose fitness is not its scenarios' rule
  tests:
  - tests/test_robust.py::test_a_robust_session_logs_every_scenario_and_score_rechecks_them
- name: bag-first-sample-lost
  area: bags
  file: ehs_episodes/ehs_episodes/bag_io.py
  before: '                continue  # a retransmitted sample'
  after: '                rows[name].pop(k)  # a retransmitted sample'
  effect: a retransmitted sample replaces the first one recorded, and then drops out
  tests:
  - tests/test_replay.py::test_a_retransmitted_sample_keeps_the_first_recording
- name: bag-stamp-nanoseconds
  area: bags
  file: ehs_episodes/ehs_episodes/bag_io.py
  before: '                self.stamps[k] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec'
  after: '                self.stamps[k] = msg.header.stamp.sec * 1_000_000_000'
  effect: sample stamps lose their sub-second part
  tests:
  - tests/test_replay.py::test_the_bag_reads_back_the_twins_samples_times_and_metrics
- name: bound-open-low-inclusive
  area: parameters
  file: ehs_common/ehs_common/parameters.py
  before: '        if self.lo_open and value <= self.lo:'
  after: '        if self.lo_open and value < self.lo:'
  effect: a positive parameter (mass, bulk modulus) accepts 0
  tests:
  - tests/test_core.py
  - tests/test_hostile.py
- name: bound-high-ignored
  area: parameters
  file: ehs_common/ehs_common/parameters.py
  before: '        if value > self.hi:'
  after: '        if False:'
  effect: no parameter has an upper bound any more
  tests:
  - tests/test_core.py::test_bad_simulation_settings_are_refused
- name: fit-interval-50-percent
  area: identification
  file: ehs_identification/ehs_identification/fit.py
  before: '        quantile = float(student_t.ppf(0.975, len(groups) - 1))'
  after: '        quantile = float(student_t.ppf(0.75, len(groups) - 1))'
  effect: 'the fit''s 95 % intervals are 50 % intervals: the truth falls outside them'
  tests:
  - tests/test_identification.py::test_a_hidden_rig_with_noise
- name: screen-chatter-unchecked
  area: screening
  file: ehs_episodes/ehs_episodes/twin_checks.py
  before: '    if share > margins.saturated:'
  after: '    if False:'
  effect: screening sends gains the twin sees chattering on the valve limits to the rig
  tests:
  - tests/test_screening.py
- name: protocol-mac-unchecked
  area: rig protocol
  file: ehs_rig/ehs_rig/rig_protocol.py
  before: '        if not hmac.compare_digest(mac, hmac.new(self.key, body, hashlib.sha256).digest()):'
  after: '        if False and not hmac.compare_digest(mac, hmac.new(self.key, body, hashlib.sha256).digest()):'
  effect: forged packets are accepted
  tests:
  - tests/test_safety.py::test_hostile_packets_are_dropped_and_counted_by_kind
- name: protocol-duplicates-accepted
  area: rig protocol
  file: ehs_rig/ehs_rig/rig_protocol.py
  before: '        if seq > self._highest:'
  after: '        if seq >= self._highest:'
  effect: a repeated packet is accepted again
  tests:
  - tests/test_safety.py::test_hostile_packets_are_dropped_and_counted_by_kind
  - tests/test_safety.py::test_lost_out_of_order_and_late_packets
- name: protocol-age-unchecked
  area: rig protocol
  file: ehs_rig/ehs_rig/rig_protocol.py
  before: '        if (delay - offset) * 1e-9 > self.max_age_s:'
  after: '        if (delay - offset) * 1e-9 > 1e9 * self.max_age_s:'
  effect: a late packet is acted on
  tests:
  - tests/test_safety.py::test_lost_out_of_order_and_late_packets
- name: spool-damping-sign
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/dynamics.py
  before: '        out[5 * B + j] = wn * (wn * (vcmd[j] - veff) - 2.0 * c[_ZETA * B + j] * rate) \'
  after: '        out[5 * B + j] = wn * (wn * (vcmd[j] - veff) - 1.0 * c[_ZETA * B + j] * rate) \'
  effect: the spool rings with half its stated damping
  tests:
  - tests/test_plant_dynamics.py::test_spool_is_the_second_order_step_response_of_its_frequency_and_damping
- name: twin-controller-ignores-file
  area: parameter files
  file: ehs_episodes/ehs_episodes/twin.py
  before: '        BacksteppingController(ReducedModel.from_parameters(r.controller_plant), spec.gains,'
  after: '        BacksteppingController(ReducedModel.from_parameters(GraphRecords().controller_plant),
    spec.gains,'
  effect: the twin's controller keeps Table 1 whatever the parameter file says
  tests:
  - tests/test_cli.py::test_the_twin_loads_the_parameter_file_the_graph_would
- name: plant-applies-refused-command
  area: supervisor
  file: ehs_plant_sim/ehs_plant_sim/plant_node.py
  before: '        if not self.supervisor.ok:'
  after: '        if False:'
  effect: a refused command still advances the simulated valve (at the 0 V it was turned into)
  tests:
  - tests/test_hostile.py::test_plant_applies_only_finite_commands_within_the_rating
- name: topic-hz-off-by-one
  area: ros tools
  file: ehs_app/ehs_app/ros_tools.py
  before: '        return (len(stamps) - 1) / (stamps[-1] - stamps[0]), len(stamps)'
  after: '        return len(stamps) / (stamps[-1] - stamps[0]), len(stamps)'
  effect: ehs topic hz counts one interval too many
  tests:
  - tests/test_ros_tools.py::test_lists_echo_and_rate
- name: sender-numbers-from-zero
  area: rig protocol
  file: ehs_rig/ehs_rig/rig_protocol.py
  before: '    return time.time_ns() // 1000'
  after: '    return 0'
  effect: a restarted device's packets are taken for replays of its old ones
  tests:
  - tests/test_safety.py::test_a_restarted_sender_is_accepted_and_its_old_packets_stay_replays
- name: graph-bridge-port-dropped
  area: cli
  file: ehs_app/ehs_app/cli/common.py
  before: '                        bridge_port=a.bridge_port, rt_priority=a.rt_priority, rt_cpu=a.rt_cpu,'
  after: '                        bridge_port=0, rt_priority=a.rt_priority, rt_cpu=a.rt_cpu,'
  effect: '--bridge-port is ignored: the bridge binds a port of its own choosing'
  tests:
  - tests/test_cli_options.py::test_the_shared_episode_and_graph_options_reach_their_records
- name: tune-stall-dropped
  area: cli
  file: ehs_app/ehs_app/cli/tune.py
  before: '                        max_velocity_fraction=a.max_velocity, stall_iterations=a.stall),'
  after: '                        max_velocity_fraction=a.max_velocity, stall_iterations=0),'
  effect: 'tune --stall is ignored: the session runs every iteration'
  tests:
  - tests/test_cli_options.py::test_the_tuning_options_reach_the_session_settings
- name: reproduce-confirms-default-gains
  area: reproduce
  file: ehs_app/ehs_app/reproduce.py
  before: '        specs += [replace(settings.spec(Gains(*r.best_gains)), reference=reference)'
  after: '        specs += [replace(settings.spec(Gains()), reference=reference)'
  effect: reproduce confirms Table 2's default gains over the graph, not the tuned ones
  tests:
  - tests/test_cli.py::test_reproduce_end_to_end_writes_table3_and_every_figure
- name: realtime-plant-halves-the-held-command
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/plant_node.py
  before: '            self.sim.advance(0.0 if stale else self._held_v)'
  after: '            self.sim.advance(0.0 if stale else 0.5 * self._held_v)'
  effect: in realtime the simulated valve gets half the command the controller sent
  tests:
  - tests/test_realtime.py::test_a_realtime_episode_records_what_its_steps_make_of_each_sample[sim-loop]
- name: batch-truth-columns-swapped
  area: twin
  file: ehs_episodes/ehs_episodes/twin_batch.py
  before: '    row[_TRUE_F], row[_TRUE_X2], row[_TRUE_X3] = tx1, tx2, tx3'
  after: '    row[_TRUE_F], row[_TRUE_X2], row[_TRUE_X3] = tx1, tx3, tx2'
  effect: the batched twin records the true net force as the force rate and back
  tests:
  - tests/test_twin_batch.py::test_modes_plants_references_and_seeds_in_one_batch
- name: resume-takes-the-saved-deployment
  area: session checks
  file: ehs_pso_tuner/ehs_pso_tuner/session_settings.py
  before: '    graph = dataclasses.replace(was, deployment=n.deployment, **where)'
  after: '    graph = dataclasses.replace(was, **where)'
  effect: a resumed session ignores the deployment asked for on its command line
  tests:
  - tests/test_tuning.py
- name: clock-offset-all-time-minimum
  area: rig protocol
  file: ehs_rig/ehs_rig/rig_protocol.py
  before: OFFSET_WINDOW_S = 1.0
  after: OFFSET_WINDOW_S = 1.0e9
  effect: a device whose clock runs slow has every packet dropped as late after a few seconds
  tests:
  - tests/test_safety.py::test_a_device_clock_300_ppm_off_runs_an_hour_with_no_packet_late
- name: device-valve-state-never-found
  area: fault drills
  file: ehs_app/ehs_app/fault_drills.py
  before: '    held = [st for t, st in states if t <= t_s]'
  after: '    held = [st for t, st in states if t < 0]'
  effect: a drill never sees that the valve was already at 0 V when it struck
  tests:
  - tests/test_faults.py::test_the_device_log_says_what_the_valve_held_at_each_moment
- name: graph-logs-removed-always
  area: graph
  file: ehs_episodes/ehs_episodes/processes.py
  before: '        if ok and not died and not killed:'
  after: '        if ok:'
  effect: a graph whose node died leaves no logs to find out why
  tests:
  - tests/test_faults.py::test_a_killed_node_puts_the_valve_at_zero_by_the_path_it_names[observer]
- name: device-clock-ppm-dropped
  area: cli
  file: ehs_app/ehs_app/cli/common.py
  before: '                        if a.device_params_file else '''', device_clock_ppm=a.device_clock_ppm,'
  after: '                        if a.device_params_file else '''', device_clock_ppm=0.0,'
  effect: '--device-clock-ppm is ignored, the simulated device keeps the host''s clock'
  tests:
  - tests/test_cli_options.py::test_the_shared_episode_and_graph_options_reach_their_records
- name: rt-loop-reads-one-slot
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '        p = params[seq % 2]'
  after: '        p = params[0]'
  effect: the realtime loop takes every parameter set from slot 0 of the double buffer
  tests:
  - tests/test_rt_loop.py::test_a_gain_set_lands_whole_at_one_sample
- name: rt-loop-command-limit-not-taken
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '        inp.safety_f[0, COMMAND_LIMIT] = p[_P_COMMAND_LIMIT]'
  after: '        pass'
  effect: a parameter set's command limit never reaches the loop's supervisor
  tests:
  - tests/test_rt_loop.py::test_a_limit_changes_with_its_set_and_a_bad_set_is_refused_whole
- name: rt-loop-ring-never-full
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '    if head - ctl[Word.TAIL] < size:'
  after: '    if True:'
  effect: the realtime loop overwrites rows nobody has taken instead of counting drops
  tests:
  - tests/test_rt_loop.py::test_a_full_ring_counts_its_drops_and_the_loop_goes_on
- name: rt-loop-watchdog-doubled
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '        if wake - last_wake > watchdog_ns:'
  after: '        if wake - last_wake > 2 * watchdog_ns:'
  effect: the realtime loop's watchdog allows twice the silence it is set to
  tests:
  - tests/test_rt_loop.py::test_a_late_wake_up_trips_the_watchdog_and_0_v_at_once
- name: rt-loop-end-keeps-the-valve
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '    valve[0] = 0.0  # whatever ended the episode: in the period it was seen'
  after: '    pass'
  effect: an episode the supervisor ends leaves the valve at its last command
  tests:
  - tests/test_rt_loop.py::test_a_fault_in_each_stage_puts_0_v_on_the_valve_in_its_period
- name: rt-loop-stop-ignored
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '        if ctl[Word.STOP] != 0:'
  after: '        if ctl[Word.STOP] > 1:'
  effect: the realtime loop ignores a stop and runs the episode to its end
  tests:
  - tests/test_rt_loop.py::test_a_stop_ends_the_episode_at_a_sample_boundary_with_0_v
- name: rt-loop-holds-the-gil
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '@njit(cache=True, nogil=True)'
  after: '@njit(cache=True)'
  effect: the realtime loop holds the interpreter lock for its whole episode
  tests:
  - tests/test_rt_loop.py::test_the_loop_runs_a_whole_episode_while_python_holds_the_gil
- name: rt-loop-allocates-per-sample
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '    r[_K1:_K1 + 3] = gains'
  after: '    r[_K1:_K1 + 3] = gains.copy()'
  effect: the realtime loop allocates an array every sample
  tests:
  - tests/test_rt_loop.py::test_the_loop_allocates_nothing_once_it_is_ready
- name: rt-loop-watchdog-end-completed
  area: realtime loop
  file: ehs_episodes/ehs_episodes/twin_batch.py
  before: '        end = EpisodeEnd.WATCHDOG'
  after: '        end = EpisodeEnd.COMPLETED'
  effect: a realtime episode the watchdog ended reads as completed
  tests:
  - tests/test_rt_loop.py::test_a_late_wake_up_trips_the_watchdog_and_0_v_at_once
- name: compiled-gains-never-sent
  area: realtime loop
  file: ehs_episodes/ehs_episodes/compiled.py
  before: '        if loop is None or loop.done or self._controller is None or self._observer is None:'
  after: '        if True:'
  effect: the compiled loop never gets the gains the controller's parameters change to mid-episode
  tests:
  - tests/test_compiled.py::test_gains_set_mid_episode_land_whole_at_one_sample
- name: compiled-guard-open
  area: realtime loop
  file: ehs_episodes/ehs_episodes/compiled.py
  before: '        if loop is None or loop.done or not self._compiled:'
  after: '        if True:'
  effect: a reference change mid-episode is accepted by the controller but never reaches the compiled loop
  tests:
  - tests/test_compiled.py::test_gains_set_mid_episode_land_whole_at_one_sample
- name: compiled-applied-is-the-command
  area: realtime loop
  file: ehs_episodes/ehs_episodes/compiled.py
  before: "            m.valve_applied_v = float(r[_COL['applied_v']])"
  after: "            m.valve_applied_v = float(r[_COL['voltage_v']])"
  effect: the compiled loop's measurement reports this sample's command as the voltage the valve held before it
  tests:
  - tests/test_compiled.py::test_a_compiled_episode_is_the_twins_to_the_last_bit
- name: compiled-rest-of-the-template
  area: realtime loop
  file: ehs_episodes/ehs_episodes/compiled.py
  before: '        loop.inputs.x0[0] = self.sim.x  # the rest the reset made'
  after: '        pass'
  effect: the compiled loop's plant starts at the reference's first force, not where the reset put it
  tests:
  - tests/test_compiled.py::test_the_loop_starts_from_the_rest_the_reset_made
- name: compiled-observer-start-of-the-template
  area: realtime loop
  file: ehs_episodes/ehs_episodes/compiled.py
  before: '        loop.inputs.initial[0] = self._initial_force_n'
  after: '        pass'
  effect: the compiled loop's observer starts at the reference's first force, not the reset's
  tests:
  - tests/test_compiled.py::test_the_loop_starts_from_the_rest_the_reset_made
- name: compiled-cpu-dropped
  area: cli
  file: ehs_app/ehs_app/cli/common.py
  before: '                        bridge_port=a.bridge_port, rt_priority=a.rt_priority, rt_cpu=a.rt_cpu,'
  after: '                        bridge_port=a.bridge_port, rt_priority=a.rt_priority,'
  effect: '--cpu is ignored: the compiled loop thread runs on any CPU'
  tests:
  - tests/test_cli_options.py::test_the_shared_episode_and_graph_options_reach_their_records
- name: compiled-short-slice-never-asked
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '        for asked, request in ((s.short_slice_ns, request_short_slice),'
  after: '        for asked, request in ((0, request_short_slice),'
  effect: under normal scheduling the loop thread keeps the fair scheduler's default slice
  tests:
  - tests/test_rt_loop.py::test_under_normal_scheduling_the_loop_thread_asks_for_a_short_slice
- name: compiled-timer-slack-never-asked
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '                               (s.timer_slack_ns, request_timer_slack)):'
  after: '                               (0, request_timer_slack)):'
  effect: under normal scheduling every wake-up of the loop thread may come 50 us late (the default timer slack)
  tests:
  - tests/test_rt_loop.py::test_under_normal_scheduling_the_loop_thread_sleeps_without_timer_slack
  - tests/test_rt_loop.py::test_a_loop_refused_sched_fifo_sleeps_as_one_at_normal_scheduling
- name: refused-fifo-keeps-fifo-settings
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '            fifo = False'
  after: '            pass'
  effect: a loop thread refused SCHED_FIFO runs at normal priority without normal scheduling's slice and slack
  tests:
  - tests/test_rt_loop.py::test_a_loop_refused_sched_fifo_sleeps_as_one_at_normal_scheduling
- name: compiled-not-the-realtime-default
  area: cli
  file: ehs_app/ehs_app/cli/common.py
  before: '        return Deployment(a.realtime_deployment)'
  after: '        return GraphOptions().deployment'
  effect: a realtime episode on the simulator runs one process per node unless --deployment compiled is given
  tests:
  - tests/test_cli_options.py::test_the_shared_episode_and_graph_options_reach_their_records
- name: compiled-whole-process-fifo
  area: realtime loop
  file: ehs_episodes/ehs_episodes/compiled.py
  before: "        priority = int(os.environ.pop('EHS_RT_PRIORITY', '0'))"
  after: "        priority = int(os.environ.get('EHS_RT_PRIORITY', '0'))"
  effect: every thread of the compiled process runs under SCHED_FIFO, the executor and the publisher with the loop
  tests:
  - tests/test_compiled.py::test_a_compiled_episode_is_the_twins_to_the_last_bit
- name: compiled-safe-hold-never-said
  area: realtime loop
  file: ehs_episodes/ehs_episodes/compiled.py
  before: '            cmd.safe_hold = not state_usable(valid, st.x1_force_n, st.x2_force_rate_n_per_s,'
  after: '            cmd.safe_hold = False and not state_usable(valid, st.x1_force_n, st.x2_force_rate_n_per_s,'
  effect: the compiled deployment's valve commands never say which one was the safe hold
  tests:
  - tests/test_compiled.py::test_a_diverging_candidate_ends_in_a_safe_hold_at_the_twins_sample
- name: rt-loop-fault-never-replayed
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '        if self.end not in (End.SAFETY_MEASUREMENT, End.SAFETY_COMMAND):'
  after: '        if True:'
  effect: a node cannot latch the fault the compiled loop's supervisor ended an episode on
  tests:
  - tests/test_rt_loop.py::test_a_fault_in_each_stage_puts_0_v_on_the_valve_in_its_period
- name: compiled-cpu-any-deployment
  area: cli
  file: ehs_episodes/ehs_episodes/graph_options.py
  before: '        if self.rt_cpu != -1 and self.deployment is not Deployment.COMPILED:'
  after: '        if False:'
  effect: --cpu is taken silently by a deployment that pins no thread
  tests:
  - tests/test_cli_options.py::test_a_compiled_loop_the_machine_cannot_run_is_refused_by_name
- name: c-sha256-constant
  area: C device
  file: ehs_device/src/sha256.c
  before: '    0x428a2f98u, 0x71374491u, 0xb5c0fbcfu, 0xe9b5dba5u, 0x3956c25bu, 0x59f111f1u, 0x923f82a4u,'
  after: '    0x428a2f98u, 0x71374491u, 0xb5c0fbcfu, 0xe9b5dba5u, 0x3956c25bu, 0x59f111f1u, 0x923f82a5u,'
  effect: every MAC the box computes is wrong; the bridge drops all its packets as forged
  tests:
  - tests/test_device_c.py::test_hmac_sha256_is_pythons_for_every_padding_case
- name: c-sha256-padding-boundary
  area: C device
  file: ehs_device/src/sha256.c
  before: '    if (s->used > EHS_SHA256_BLOCK - 8u) {  /* no room for the length: one more block */'
  after: '    if (s->used > EHS_SHA256_BLOCK - 9u) {  /* no room for the length: one more block */'
  effect: a message of 55 bytes modulo 64 hashes wrong (an empty block too many)
  tests:
  - tests/test_device_c.py::test_hmac_sha256_is_pythons_for_every_padding_case
- name: c-pack-flags-high-byte
  area: C device
  file: ehs_device/src/device.c
  before: '    out[7] = (uint8_t)(p->flags >> 8);'
  after: '    out[7] = 0;'
  effect: a flag above bit 7 never reaches the bridge
  tests:
  - tests/test_device_c.py::test_every_packet_kind_packs_to_the_same_bytes_in_c_and_python
- name: c-mac-never-compared
  area: C device
  file: ehs_device/src/device.c
  before: '    return diff == 0;'
  after: '    return diff == 0 || 1;'
  effect: the box obeys forged commands
  tests:
  - tests/test_device_c.py::test_the_c_receiver_gives_the_bridges_verdict_on_every_kind_of_bad_packet
- name: c-duplicate-taken-for-out-of-order
  area: C device
  file: ehs_device/src/device.c
  before: '    if (f->seen >> back & 1u) return EHS_DUPLICATED;'
  after: '    if (f->seen >> back & 2u) return EHS_DUPLICATED;'
  effect: a duplicated command is counted as out of order (and the lost count goes wrong)
  tests:
  - tests/test_device_c.py::test_the_c_receiver_gives_the_bridges_verdict_on_every_kind_of_bad_packet
- name: c-late-never-dropped
  area: C device
  file: ehs_device/src/device.c
  before: '                if ((uint64_t)(delay - offset) > max_age_ns) o = EHS_LATE;'
  after: '                if ((uint64_t)(delay - offset) > max_age_ns * 2u) o = EHS_LATE;'
  effect: a command 0.6 s old is obeyed
  tests:
  - tests/test_device_c.py::test_the_c_receiver_gives_the_bridges_verdict_on_every_kind_of_bad_packet
- name: c-command-not-clamped
  area: C device
  file: ehs_device/src/device.c
  before: '        if (v > c->voltage_limit_v) v = c->voltage_limit_v;'
  after: '        if (v > c->voltage_limit_v * 10.0) v = c->voltage_limit_v;'
  effect: the box drives the valve beyond its rating when a command asks it to
  tests:
  - tests/test_device_c.py::test_the_c_device_sends_what_the_python_device_sends_to_the_last_byte
- name: c-watchdog-one-period-late
  area: C device
  file: ehs_device/src/device.c
  before: '    int safe = !d->have_command || (int64_t)(now - d->last_command_ns) > (int64_t)d->config.watchdog_ns;'
  after: '    int safe = !d->have_command || (int64_t)(now - d->last_command_ns) > (int64_t)d->config.watchdog_ns + 1000000;'
  effect: a lost link holds the last voltage one period longer than the stated watchdog
  tests:
  - tests/test_device_c.py::test_the_c_device_sends_what_the_python_device_sends_to_the_last_byte
- name: c-reset-done-never-set
  area: C device
  file: ehs_device/src/device.c
  before: '        } else if (d->hooks.rest(d->hooks.ctx, p.a) == 0) {'
  after: '        } else if (d->hooks.rest(d->hooks.ctx, p.a) == 0 && 0) {'
  effect: the box never obeys a RESET, so never acknowledges one, and no episode starts
  tests:
  - tests/test_device_c.py::test_the_c_device_sends_what_the_python_device_sends_to_the_last_byte
- name: c-posix-wrong-key-accepted
  area: C device
  file: ehs_device/examples/posix_device.c
  before: '    if (st.st_mode & 077) return -2;'
  after: '    if (st.st_mode & 0) return -2;'
  effect: the example box takes a key file others can read
  tests:
  - tests/test_device_c.py::test_the_posix_example_device_refuses_a_key_others_can_read
- name: device-impl-dropped
  area: cli
  file: ehs_app/ehs_app/cli/common.py
  before: '                        device_impl=a.device_impl,'
  after: '                        device_impl=''python'','
  effect: '--device-impl c is ignored, the bridge talks to the Python device'
  tests:
  - tests/test_cli_options.py::test_the_shared_episode_and_graph_options_reach_their_records
- name: device-impl-not-passed-to-the-device
  area: graph
  file: ehs_episodes/ehs_episodes/processes.py
  before: '            ''--impl'', self.options.device_impl,'
  after: '            ''--impl'', ''python'','
  effect: the graph starts the Python device whatever device_impl says
  tests:
  - tests/test_device_c.py::test_a_bridge_episode_runs_against_the_c_device
- name: bridge-reset-never-retried
  area: rig protocol
  file: ehs_rig/ehs_rig/bridge_node.py
  before: '                self.driver.retry_reset()'
  after: '                pass'
  effect: a lost RESET leaves the episode waiting until the runner gives up
  tests:
  - tests/test_bridge.py::test_a_lost_reset_is_sent_again_as_the_same_request_until_acknowledged
- name: bridge-any-reset-done-counts
  area: rig protocol
  file: ehs_rig/ehs_rig/rig_driver.py
  before: '                p.ack == self._reset[0]'
  after: '                p.ack >= 0'
  effect: a late acknowledgement of an older RESET lets samples through before the rig rests
  tests:
  - tests/test_bridge.py::test_a_lost_reset_is_sent_again_as_the_same_request_until_acknowledged
- name: bridge-restarted-device-never-taken
  area: rig protocol
  file: ehs_rig/ehs_rig/rig_protocol.py
  before: '            self._highest = -1'
  after: '            pass'
  effect: a box without a clock that restarted is taken for a replay until the bridge restarts
  tests:
  - tests/test_bridge.py::test_a_restarted_device_numbering_from_zero_is_taken_once_it_acknowledges_the_reset
- name: bridge-old-numbering-taken-after-restart
  area: rig protocol
  file: ehs_rig/ehs_rig/rig_protocol.py
  before: '            self._retired = max(self._retired, self._highest)'
  after: '            pass'
  effect: one old packet replayed after a clockless box restarted is taken for another restart, and every packet of the box is a replay from then on
  tests:
  - tests/test_bridge.py::test_a_restarted_device_numbering_from_zero_is_taken_once_it_acknowledges_the_reset
- name: bridge-unacknowledged-reset-starts
  area: rig protocol
  file: ehs_rig/ehs_rig/bridge_node.py
  before: '        if self._awaiting_reset and \'
  after: '        if False and \'
  effect: an episode starts on a rig that never acknowledged its RESET, and waits for samples that never come
  tests:
  - tests/test_bridge.py::test_a_reset_never_acknowledged_refuses_the_start_naming_it
- name: python-device-obeys-reset-retries
  area: rig protocol
  file: ehs_plant_sim/ehs_plant_sim/sim_device.py
  before: '                if p.ref == 0 or p.ref != self._last_reset:'
  after: '                if True:'
  effect: a retried RESET moves the rig again after the episode began
  tests:
  - tests/test_device_c.py::test_the_c_device_sends_what_the_python_device_sends_to_the_last_byte
- name: c-device-obeys-reset-retries
  area: C device
  file: ehs_device/src/device.c
  before: '        if (p.ref != 0 && p.ref == d->last_reset) {'
  after: '        if (0) {'
  effect: a retried RESET moves the rig again after the episode began
  tests:
  - tests/test_device_c.py::test_the_c_device_sends_what_the_python_device_sends_to_the_last_byte
- name: rt-rights-not-checked
  area: realtime loop
  file: ehs_episodes/ehs_episodes/processes.py
  before: '        check_realtime_rights(self.options)'
  after: '        pass'
  effect: a loop the OS refuses SCHED_FIFO runs at normal priority with only a warning
  tests:
  - tests/test_cli_options.py::test_a_refused_rt_priority_stops_the_graph_before_it_starts_unless_allowed
- name: rt-rights-allow-ignored
  area: realtime loop
  file: ehs_episodes/ehs_episodes/processes.py
  before: '    if prio and not options.allow_normal_scheduling and (why := fifo_refusal(prio)):'
  after: '    if prio and (why := fifo_refusal(prio)):'
  effect: --allow-normal-scheduling does not let the user go on
  tests:
  - tests/test_cli_options.py::test_a_refused_rt_priority_stops_the_graph_before_it_starts_unless_allowed
- name: rig-check-p2-sign
  area: rig check
  file: ehs_rig/ehs_rig/rig_check.py
  before: "EXPECTED_SIGN = {'force_n': 1, 'p1_pa': 1, 'p2_pa': -1}"
  after: "EXPECTED_SIGN = {'force_n': 1, 'p1_pa': 1, 'p2_pa': 1}"
  effect: a rig check expects the rod-end pressure to rise under a positive command
  tests:
  - tests/test_rig_check.py::test_a_rig_wired_as_the_model_passes_and_the_valve_ends_at_0_v
  - tests/test_rig_check.py::test_each_miswiring_is_refused_by_its_own_finding
- name: rig-check-force-reversed-passes
  area: rig check
  file: ehs_rig/ehs_rig/rig_check.py
  before: "    if v['force_n'] == 'reversed' and 'ok' not in (v['p1_pa'], v['p2_pa']):"
  after: "    if v['force_n'] == 'reversed' and 'ok' not in (v['p1_pa'], v['p2_pa']) and False:"
  effect: a reversed valve is called a reversed load cell
  tests:
  - tests/test_rig_check.py::test_each_miswiring_is_refused_by_its_own_finding
  - tests/test_rig_check.py::test_rig_check_passes_the_simulated_box_and_refuses_it_with_a_reversed_valve
- name: rig-check-one-pulse-sign
  area: rig check
  file: ehs_rig/ehs_rig/rig_check.py
  before: '        for sign in (1.0, -1.0):'
  after: '        for sign in (1.0, 1.0):'
  effect: the check pulses one way only, so a drift of the rig at rest does not cancel
  tests:
  - tests/test_rig_check.py::test_a_rig_wired_as_the_model_passes_and_the_valve_ends_at_0_v
- name: rig-check-period-mean-delay
  area: rig check
  file: ehs_rig/ehs_rig/rig_check.py
  before: '            i = np.flatnonzero(inside)[np.argmin(late[inside])]'
  after: '            i = np.flatnonzero(inside)[np.argmax(late[inside])]'
  effect: the device period follows the slowest arrivals, so a stall of the link reads as a clock error
  tests:
  - tests/test_rig_check.py::test_the_device_period_is_the_lower_envelope_not_the_mean_delay
- name: rig-check-no-noise-check
  area: rig check
  file: ehs_rig/ehs_rig/rig_check.py
  before: '            if s.std > settings.noise_factor * max(s.expected_std, 1e-12):'
  after: '            if s.std > 100 * settings.noise_factor * max(s.expected_std, 1e-12):'
  effect: a sensor four times noisier than the rig file says passes
  tests:
  - tests/test_rig_check.py::test_noise_a_period_off_the_files_silence_and_a_reading_out_of_limits_are_refused
- name: rig-init-force-limit-table1
  area: rig file
  file: ehs_rig/ehs_rig/rig_file.py
  before: '    force = 0.95 * plant.max_force_n'
  after: '    force = 0.95 * PlantParameters().max_force_n'
  effect: the rig file's force limit stays Table 1's whatever the rig's stiffness and stroke
  tests:
  - tests/test_rig_check.py::test_rig_init_writes_a_file_every_node_loads_with_limits_from_its_geometry
- name: bridge-port-overrides-rig-file
  area: rig file
  file: ehs_episodes/ehs_episodes/processes.py
  before: "                **({'bind_port': self.options.bridge_port} if self.options.bridge_port else {})}"
  after: "                'bind_port': self.options.bridge_port or 47110}"
  effect: a rig file's bind_port is overridden by the default port of the command line
  tests:
  - tests/test_rig_check.py::test_a_rig_files_link_reaches_the_bridge_the_graph_would_start
- name: observer-applied-is-latest
  area: observer
  file: ehs_observer/ehs_observer/state_step.py
  before: "            v = heard_command(applied_v) if self.command_input == 'applied' else self._latest_v"
  after: '            v = self._latest_v'
  effect: a realtime observer takes the last command heard, not the voltage the valve held
  tests:
  - tests/test_observer_step.py::test_applied_takes_what_the_valve_held_whatever_commands_were_heard
- name: observer-node-drops-applied
  area: observer
  file: ehs_observer/ehs_observer/observer_node.py
  before: '                                            m.valve_applied_v, m.rig_sample))'
  after: '                                            0.0, m.rig_sample))'
  effect: the observer node ignores the voltage the rig reports its valve held
  tests:
  - tests/test_nodes.py::test_a_realtime_observer_takes_the_voltage_the_rig_reports
- name: failures-then-cvar-is-cvar
  area: robust rules
  file: ehs_pso_tuner/ehs_pso_tuner/robust.py
  before: '        return sum(bool(x) for x in failed) * (penalty + 1.0) + cvar'
  after: '        return cvar'
  effect: failures-then-cvar ranks as the plain CVaR, flat when every candidate fails somewhere
  tests:
  - tests/test_robust.py::test_failures_then_cvar_ranks_by_failed_scenarios_first_then_by_the_cvar
- name: robust-scenario-never-failed
  area: robust rules
  file: ehs_pso_tuner/ehs_pso_tuner/evaluators.py
  before: '                                    kind is not OutcomeKind.SCORED)'
  after: '                                    False)'
  effect: a penalised scenario is logged as scored, and failures-then-cvar counts none
  tests:
  - tests/test_robust.py::test_a_failures_first_session_logs_each_failure_and_score_rechecks_the_count
- name: record-gives-up-on-not-ready
  area: ros tools
  file: ehs_app/ehs_app/cli/ros.py
  before: '        if started.success or not started.not_ready or time.monotonic() > deadline:'
  after: '        if True:'
  effect: ./ehs record fails on a loaded machine whose recorder has not yet matched its topics
  tests:
  - tests/test_ros_tools.py::test_record_asks_again_while_the_recorder_is_not_ready
- name: observer-lost-samples-not-predicted
  area: observer
  file: ehs_observer/ehs_observer/state_step.py
  before: '            self.source.predict(voltage_v)'
  after: '            pass'
  effect: a realtime Kalman observer falls a period behind the rig for each reading the link lost
  tests:
  - tests/test_observer_step.py::test_samples_whose_readings_never_came_are_predicted_over
- name: observer-gap-ignores-rig-numbering
  area: observer
  file: ehs_observer/ehs_observer/state_step.py
  before: '                (rig_sample - rig_last if rig_sample >= 0 and rig_last >= 0'
  after: '                (sample - self.last_sample if rig_sample >= 0 and rig_last >= 0'
  effect: readings a bridge dropped (it numbers what it forwards) are not predicted over
  tests:
  - tests/test_observer_step.py::test_samples_whose_readings_never_came_are_predicted_over
- name: fault-kind-force-rate-is-watchdog
  area: supervisor
  file: ehs_common/ehs_common/outcomes.py
  before: '        return self in (FaultKind.MEASUREMENT_WATCHDOG, FaultKind.COMMAND_WATCHDOG)'
  after: '        return self in (FaultKind.MEASUREMENT_WATCHDOG, FaultKind.COMMAND_WATCHDOG, FaultKind.FORCE_RATE)'
  effect: a force-rate trip ends the episode as a watchdog, not as the gains' safety limit (retried, not scored)
  tests:
  - tests/test_outcomes.py::test_only_what_the_gains_cause_is_a_result
- name: rig-check-bounds-drop-p2
  area: supervisor
  file: ehs_rig/ehs_rig/safety.py
  before: '                         self.p2_max_pa])'
  after: '                         3.5e9])'
  effect: a rod-end pressure above its limit no longer trips the supervisor or the rig check
  tests:
  - tests/test_safety.py
- name: rig-check-period-no-resync-segments
  area: rig check
  file: ehs_rig/ehs_rig/rig_check.py
  before: '    segment = np.concatenate([[0], np.cumsum(np.abs(np.diff(lb)) > 2 * nominal_s)])'
  after: '    segment = np.zeros(len(lb), dtype=int)'
  effect: a simulated box that stalled and resynchronised reads as a clock several percent slow
  tests:
  - tests/test_rig_check.py::test_the_device_period_is_the_lower_envelope_not_the_mean_delay
- name: measured-derivative-ignores-lost-readings
  area: measured
  file: ehs_observer/ehs_observer/differentiator.py
  before: '        if lost > 0:'
  after: '        if False:'
  effect: after readings the link dropped, the measured force rate reads the gap's rise as one period's (the law kicks)
  tests:
  - tests/test_core.py::test_lost_readings_are_spanned_by_the_derivative
  - tests/test_observer_step.py::test_the_measured_force_rate_spans_the_readings_that_never_came
- name: measured-lost-readings-not-counted
  area: measured
  file: ehs_observer/ehs_observer/state_step.py
  before: '            self._predict_lost(lost, 0.0)  # a derivative spans the lost periods too'
  after: '            pass'
  effect: the measured mode's step does not tell the derivative of readings that never came
  tests:
  - tests/test_observer_step.py::test_the_measured_force_rate_spans_the_readings_that_never_came
- name: bridge-force-rate-on-forwarded-samples
  area: supervisor
  file: ehs_rig/ehs_rig/bridge_node.py
  before: '        if not self.supervisor.measurement(s.device_sample - self._device_origin, s.force_n,'
  after: '        if not self.supervisor.measurement(k, s.force_n,'
  effect: a PC stall that dropped readings reads the force's rise over it as a rate over a few periods and trips the force-rate fault
  tests:
  - tests/test_bridge.py::test_the_force_rate_is_taken_over_the_devices_samples_not_those_forwarded
- name: fit-bridges-every-gap
  area: identification
  file: ehs_identification/ehs_identification/fit.py
  before: '        for b, e in _bridged_runs(present, max_gap if split_at_gaps else n):'
  after: '        for b, e in _bridged_runs(present, n):'
  effect: the fit runs through a link's long gaps with the drive guessed, and takes the device's watchdog for the model (bulk modulus 41 % low)
  tests:
  - tests/test_identification.py::test_a_gap_longer_than_the_device_holds_on_ends_a_segment
- name: fused-observer-takes-latest-command
  area: observer
  file: ehs_observer/ehs_observer/observer_node.py
  before: "        return 'applied' if self.fused and option == 'matched' else option"
  after: "        return 'latest' if self.fused else option"
  effect: the fused bridge loop's Kalman observer takes the last command heard, which the device held a period late in 135 of 500 idle periods
  tests:
  - tests/test_realtime.py::test_a_realtime_episode_records_what_its_steps_make_of_each_sample
- name: eso-error-not-in-x3
  area: observer
  file: ehs_observer/ehs_observer/eso.py
  before: '    a[2, 3] = 1.0  # d enters x3'''
  after: '    a[1, 3] = 1.0  # d enters x3'''
  effect: the extended state is put in the force rate's channel, where the valve does not act, and finds the wrong error
  tests:
  - tests/test_eso.py::test_the_lumped_error_is_found_on_a_rig_the_model_gets_wrong
- name: eso-no-disturbance-noise
  area: observer
  file: ehs_observer/ehs_observer/eso.py
  before: '    q[3, 3] += s.disturbance_noise ** 2 * period_s  # the random walk''s increment per period'
  after: '    q[3, 3] += s.disturbance_noise ** 2  # the random walk''s increment per period'
  effect: the lumped error's random walk is taken per second, not per period, and the observer's bandwidth is 30 times what its setting says
  tests:
  - tests/test_eso.py::test_the_gain_is_the_kalman_recursions_limit
- name: law-lumped-error-added
  area: law
  file: ehs_controller/ehs_controller/backstepping.py
  before: '    return float((phi1_of(m, x1) * x2 + x3d_dot - k3 * e3 - d) / phi2_of(m, x1))'
  after: '    return float((phi1_of(m, x1) * x2 + x3d_dot - k3 * e3 + d) / phi2_of(m, x1))'
  effect: the law doubles the lumped error an extended-state observer found instead of cancelling it
  tests:
  - tests/test_core.py::test_a_lumped_error_cancelled_in_eq_12_leaves_the_designed_cascade
- name: plant-outruns-the-recorder
  area: graph
  file: ehs_plant_sim/ehs_plant_sim/plant_node.py
  before: '        return (self.recorded and not self._realtime'
  after: '        return (False and self.recorded and not self._realtime'
  effect: a starved recorder falls behind a lockstep episode by more than the history and its
    bag loses samples (scored on a prefix)
  tests:
  - tests/test_recorder_pacing.py::test_the_plant_holds_a_sample_until_the_recorder_has_caught_up
- name: recorder-progress-counts-the-fastest-topic
  area: graph
  file: ehs_episodes/ehs_episodes/recorder_node.py
  before: '        done = min(counts[topics.CLOCK], *(counts[t] for t in self._required))'
  after: '        done = max(counts[topics.CLOCK], *(counts[t] for t in self._required))'
  effect: the simulator paces itself on the recorder's fastest topic; the slowest can still lose
    samples
  tests:
  - tests/test_recorder_pacing.py::test_the_recorder_reports_the_slowest_recorded_topic
- name: plant-waits-for-the-recorder-forever
  area: graph
  file: ehs_plant_sim/ehs_plant_sim/plant_node.py
  before: '            if now - self._held_since > opts.recorder_timeout_s:'
  after: '            if now - self._held_since > opts.recorder_timeout_s * 1e9:'
  effect: a recorder that died mid-episode leaves the episode running forever instead of failing
  tests:
  - tests/test_recorder_pacing.py::test_the_plant_holds_a_sample_until_the_recorder_has_caught_up
- name: batch-law-ignores-the-eso-estimate
  area: twin
  file: ehs_episodes/ehs_episodes/twin_batch.py
  before: '                                   d if ctl_comp[b] != 0.0 else 0.0)'
  after: '                                   0.0)'
  effect: the batched twin (and the compiled loop) tune an ESO loop without its cancellation
    while the nodes cancel it
  tests:
  - tests/test_twin_batch.py::test_the_eso_with_the_pressures_and_without_its_compensation
- name: compensation-switch-ignored
  area: law
  file: ehs_controller/ehs_controller/command_step.py
  before: '                               disturbance_n_per_s if self.compensate else 0.0)'
  after: '                               disturbance_n_per_s)'
  effect: compensate_disturbance false still cancels the estimate in the nodes and the twin
  tests:
  - tests/test_twin_batch.py::test_the_eso_with_the_pressures_and_without_its_compensation
- name: controller-node-drops-the-disturbance
  area: graph
  file: ehs_controller/ehs_controller/controller_node.py
  before: '                             s.x3_net_force_n, s.valid, s.disturbance_n_per_s)'
  after: '                             s.x3_net_force_n, s.valid)'
  effect: the graph's controller never cancels the ESO's estimate; the twin does
  tests:
  - tests/test_graph.py::test_eso_mode_and_its_compensation_switched_at_runtime_equal_the_twin
- name: observer-node-publishes-no-disturbance
  area: graph
  file: ehs_observer/ehs_observer/observer_node.py
  before: '        out.disturbance_n_per_s = est.disturbance_n_per_s'
  after: '        out.disturbance_n_per_s = 0.0'
  effect: the state topic carries no lumped-error estimate, so nothing cancels it
  tests:
  - tests/test_graph.py::test_eso_mode_and_its_compensation_switched_at_runtime_equal_the_twin
- name: compiled-loop-publishes-no-disturbance
  area: realtime
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '    r[_NU + 3], r[_NU + 4], r[_NU + 5] = last[LAST_U], last[LAST_SATURATED], last[LAST_D]'
  after: '    r[_NU + 3], r[_NU + 4], r[_NU + 5] = last[LAST_U], last[LAST_SATURATED], 0.0'
  effect: the compiled loop's states carry no lumped-error estimate on the topic and in the bag
  tests:
  - tests/test_compiled.py::test_a_compiled_episode_is_the_twins_to_the_last_bit
- name: cli-compensate-flag-ignored
  area: cli
  file: ehs_app/ehs_app/cli/common.py
  before: "                       compensate_disturbance=a.compensate == 'on')"
  after: "                       compensate_disturbance=True)"
  effect: --compensate off still cancels the estimate and the bag says so
  tests:
  - tests/test_cli.py::test_an_eso_episode_states_its_compensation_in_its_bag
- name: eso-design-change-not-checked
  area: observer
  file: ehs_observer/ehs_observer/observer_node.py
  before: '                                     check=lambda e: self._design_problem(eso=e))'
  after: '                                     check=lambda e: None)'
  effect: an impossible eso.* design is taken and the node fails at the next rebuild
  tests:
  - tests/test_nodes.py::test_the_eso_design_is_its_own_parameters_checked_whole
- name: batch-compensates-when-told-not-to
  area: twin
  file: ehs_episodes/ehs_episodes/twin_batch.py
  before: '                                   d if ctl_comp[b] != 0.0 else 0.0)'
  after: '                                   d)'
  effect: the batched twin and the compiled loop cancel the estimate with --compensate off
  tests:
  - tests/test_eso.py::test_on_a_rig_30_percent_off_the_eso_loop_holds_where_the_kalman_loop_fails
- name: doubt-never-widens-the-upper-side
  area: identification
  file: ehs_identification/ehs_identification/fit.py
  before: '            up = np.maximum(up, np.maximum(lo_shift, hi_shift))'
  after: '            up = np.maximum(up, 0.0 * hi_shift)'
  effect: a bulk modulus that absorbed more entrained air than the structure holds keeps its noise interval above it, and misses the rig
  tests:
  - tests/test_identification.py::test_an_interval_holds_a_rig_whose_unfreed_air_moved
- name: doubt-taken-for-unused
  area: identification
  file: ehs_identification/ehs_identification/fit.py
  before: '                if not ends and np.array_equal(moved.errors_at(prob, theta), err,'
  after: '                if not ends and not np.array_equal(moved.errors_at(prob, theta), err,'
  effect: a doubt on a value the structure uses is skipped as if its effect were off, and the intervals count noise only
  tests:
  - tests/test_identification.py::test_an_interval_holds_a_rig_whose_unfreed_air_moved
- name: study-ignores-its-modes
  area: study
  file: ehs_app/ehs_app/study.py
  before: '        for mode in modes:'
  after: '        for mode in MODES:'
  effect: '`./ehs study --modes eso` runs every mode anyway: three times the sessions, rows the user did not ask for'
  tests:
  - tests/test_study.py::test_a_tiny_study_writes_its_tables_and_resumes
- name: bridge-loop-end-without-safe-hold
  area: bridge loop
  file: ehs_episodes/ehs_episodes/rt_bridge.py
  before: '    fault = end != End.COMPLETED.value and end != End.STOPPED.value'
  after: '    fault = False'
  effect: a fault in the compiled bridge loop puts 0 V on the valve but the device is not told it is a safe hold
  tests:
  - tests/test_rt_bridge.py::test_a_reading_beyond_the_limits_gets_0_v_with_safe_hold_in_its_period
- name: bridge-loop-rate-on-episode-count
  area: bridge loop
  file: ehs_episodes/ehs_episodes/rt_bridge.py
  before: '        commands = lane_answer(k, ref - origin, kt, 0, 0, inp, out.rows, out.last, gains, lanes,'
  after: '        commands = lane_answer(k, k + 1, kt, 0, 0, inp, out.rows, out.last, gains, lanes,'
  effect: the supervisor's force-rate check of the bridge loop runs on a numbering that is not the device's
  tests:
  - tests/test_rt_bridge.py::test_the_force_rate_is_judged_on_the_devices_own_count
- name: bridge-loop-takes-readings-before-reset-ack
  area: bridge loop
  file: ehs_episodes/ehs_episodes/rt_bridge.py
  before: '        if w[LinkWord.EXPECT_RESET] != 0:  # (as the bridge node: nothing before the RESET''s'
  after: '        if False:  # (as the bridge node: nothing before the RESET''s'
  effect: readings from before the device came to rest become the episode's first samples
  tests:
  - tests/test_rt_bridge.py::test_readings_before_the_resets_acknowledgement_are_not_samples
- name: bridge-loop-applied-is-its-own-command
  area: bridge loop
  file: ehs_episodes/ehs_episodes/rt_bridge.py
  before: '        applied[0] = fields[_D]  # what the valve held, as the device reports it'
  after: '        applied[0] = applied[0]  # what the valve held, as the device reports it'
  effect: the recorded valve drive is the loop's last command, not what the device says its valve held
  tests:
  - tests/test_rt_bridge.py::test_readings_before_the_resets_acknowledgement_are_not_samples
- name: bridge-link-sequence-not-taken-back
  area: rig protocol
  file: ehs_rig/ehs_rig/rig_driver.py
  before: '        self._sender.sequence = state.sequence'
  after: '        self._sender.sequence = self._sender.sequence'
  effect: after a compiled bridge episode the node numbers its packets below the loop's, and the device drops them as replays
  tests:
  - tests/test_rt_bridge.py::test_the_loop_answers_the_devices_readings_with_the_twins_numbers
- name: compiled-bridge-link-never-reclaimed
  area: realtime loop
  file: ehs_episodes/ehs_episodes/compiled.py
  before: '        if isinstance(loop, BridgeLoop) and not loop.given_back:'
  after: '        if False:'
  effect: after a compiled bridge episode the node never takes the link back, so its receiver stays parked and the next reset is never acknowledged
  tests:
  - tests/test_compiled.py::test_a_bridge_episode_runs_in_the_loop_thread_and_hands_the_link_back
- name: compiled-diagnostics-keep-fused-stages
  area: realtime loop
  file: ehs_episodes/ehs_episodes/compiled.py
  before: '                      if not k.startswith((''stage_'', ''late_by_'')) and k != ''late_periods''}'
  after: '                      if True}'
  effect: every compiled episode reports fused-loop stage times of 0.000 ms that nothing measured
  tests:
  - tests/test_compiled.py::test_a_bridge_episode_runs_in_the_loop_thread_and_hands_the_link_back
- name: lanes-block-last-lane-left
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/dynamics.py
  before: '        n = min(B, lanes - first)'
  after: '        n = min(B - 1, lanes - first)'
  effect: the last lane of every full block of 8 never moves (the batched twin's 8th, 16th...
    episode stands at rest)
  tests:
  - tests/test_plant_dynamics.py::test_lanes_advance_each_plant_exactly_as_alone
- name: lanes-relief-opens-below-cracking
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/dynamics.py
  before: '        q1 = q1 - krel * (p1 - prel) if relief and p1 > prel else q1'
  after: '        q1 = q1 - krel * (p1 - prel) if relief and p1 < prel else q1'
  effect: the head side's relief valve is open below its cracking pressure and shut above it
  tests:
  - tests/test_rig_model.py::test_chamber_pressures_stay_between_vapour_and_relief
  - tests/test_rig_model.py::test_the_whole_rig_model_matches_solve_ivp
- name: exp-range-reduction-coarse
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/elementary.py
  before: '    r = x - k * _LN2_HI - k * _LN2_LO'
  after: '    r = x - k * _LN2_HI'
  effect: the friction's exp is off by up to 1e-6 relative (ln 2's low part left out)
  tests:
  - tests/test_plant_dynamics.py::test_the_plants_exp_and_tanh_are_libms_within_two_ulps_in_lanes_and_alone
- name: tanh-small-branch-too-narrow
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/elementary.py
  before: '    small = a < _TANH_SMALL'
  after: '    small = a < 0.0625'
  effect: tanh near 0.1 from 1 - 2 / (e^2x + 1), which cancels (tens of ulp off)
  tests:
  - tests/test_plant_dynamics.py::test_the_plants_exp_and_tanh_are_libms_within_two_ulps_in_lanes_and_alone
- name: fit-jacobian-lanes-unweighted
  area: identification
  file: ehs_identification/ehs_identification/fit.py
  before: '            return [_weighted(e, keep, w) for e in self.errors_many(part, list(thetas))]'
  after: '            return [_weighted(e, keep, np.ones_like(w)) for e in self.errors_many(part, list(thetas))]'
  effect: the Jacobian's columns are differences of unweighted residuals from a weighted one,
    so the fit steps nowhere near the minimum
  tests:
  - tests/test_identification.py::test_without_noise_the_fit_recovers_the_hidden_values_exactly
- name: receiver-goes-on-without-the-offset
  area: rig protocol
  file: ehs_rig/ehs_rig/rig_protocol.py
  before: '        if offset_ns is not None:'
  after: '        if False:'
  effect: after a compiled episode the bridge forgets the device clock's offset, and a late
    reading sets a new, too large one (late readings pass as fresh)
  tests:
  - tests/test_safety.py::test_a_receiver_goes_on_from_the_numbering_and_offset_another_left
- name: lanes-adiabatic-air-taken-isothermal
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/dynamics.py
  before: '            polytropic |= c[j, _NPOLY] != 1.0'
  after: '            polytropic |= c[j, _NPOLY] == 0.0'
  effect: a rig set to adiabatic air (n = 1.4) is integrated with the isothermal law; its
    chambers are too soft near atmospheric pressure
  tests:
  - tests/test_rig_model.py::test_adiabatic_air_is_integrated_with_its_index_at_low_pressure
- name: observer-zoh-over-half-a-period
  area: observer
  file: ehs_observer/ehs_observer/discretise.py
  before: '    ms = la.expm(period_s * em)[:n, :]'
  after: '    ms = la.expm(0.5 * period_s * em)[:n, :]'
  effect: the Kalman and ESO models step half a period per sample; their estimates lag the
    rig
  tests:
  - tests/test_kalman.py::test_the_observers_discretisation_is_scipy_signals
- name: derivative-low-pass-corner-doubled
  area: observer
  file: ehs_observer/ehs_observer/discretise.py
  before: '    gain = period_s / (2.0 * tau + period_s)'
  after: '    gain = period_s / (tau + period_s)'
  effect: the force derivative's low-pass lets through twice the bandwidth asked for, and its
    DC gain is no longer 1
  tests:
  - tests/test_kalman.py::test_the_observers_discretisation_is_scipy_signals
- name: retraction-flow-without-the-area-ratio
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/dynamics.py
  before: '        u = vin if vp >= 0.0 else gamma * vin'
  after: '        u = vin'
  effect: retracting, the valve's flow is taken as if extending (the area ratio of eq. 3
    left out); the piston pulls back at the wrong speed
  tests:
  - tests/test_plant_dynamics.py::test_trajectory_matches_solve_ivp
- name: misspelled-parameter-key-accepted
  area: parameters
  file: ehs_episodes/ehs_episodes/node_parameters.py
  before: '            if key not in known and key not in ROS_BUILTIN:'
  after: '            if key not in known and key not in ROS_BUILTIN and False:'
  effect: a parameter file's misspelled key is passed over in silence; the value the user
    meant is never set
  tests:
  - tests/test_cli.py::test_a_bad_parameter_file_is_one_line_on_every_command
- name: zero-particles-accepted
  area: pso
  file: ehs_pso_tuner/ehs_pso_tuner/pso.py
  before: '        if self.particles < 1 or self.iterations < 1:'
  after: '        if self.particles < 0 or self.iterations < 1:'
  effect: a swarm of 0 particles is taken; the session tunes nothing
  tests:
  - tests/test_cli.py::test_bad_input_is_an_error_message
- name: graph-episodes-of-two-periods-run
  area: graph
  file: ehs_episodes/ehs_episodes/graph.py
  before: '    if len({spec.period_s for spec, _ in episodes}) != 1:'
  after: '    if len({spec.period_s for spec, _ in episodes}) > 2:'
  effect: a second episode at another period runs at the first's, silently
  tests:
  - tests/test_graph.py::test_episodes_of_two_periods_are_refused_before_a_graph_starts
- name: commission-resume-redoes-identification
  area: identification
  file: ehs_app/ehs_app/commission.py
  before: '        if stage in done:'
  after: "        if stage in done and stage != 'identify':"
  effect: a resumed commissioning fits the model again (tens of seconds) though its stage
    was done
  tests:
  - tests/test_commission.py::test_commissioning_a_hidden_rig_behind_the_bridge
- name: paper-plant-multiplies-by-reciprocals
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/dynamics.py
  before: '        q2 = kv * u / gamma if exact else kv * u * c[_INV_GAMMA * B + j]'
  after: '        q2 = kv * u * c[_INV_GAMMA * B + j]'
  effect: the paper plant's rod-side flow an ulp off, so ./ehs reproduce's Table 3 is no longer
    the paper model's to the last bit
  tests:
  - tests/test_plant_dynamics.py::test_the_paper_plant_is_integrated_as_the_paper_divides_to_the_last_bit
- name: rig-chambers-fold-swapped
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/dynamics.py
  before: '        d2 = beta / v2 * (a2 * vp - q2) if exact else num2 * (a2 * vp - q2) * (g1 * inv)'
  after: '        d2 = beta / v2 * (a2 * vp - q2) if exact else num2 * (a2 * vp - q2) * (g2 * inv)'
  effect: the rig's rod-side pressure rate divided by the head side's volume and bulk modulus
  tests:
  - tests/test_rig_model.py::test_the_rig_right_hand_side_is_its_equations_within_a_few_ulps
- name: rig-orifice-laminar-reciprocal-without-the-band
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/dynamics.py
  before: '        c[lam], c[turb] = 1.0 / math.sqrt(_DP_LAMINAR_PA * c[ref]), 1.0 / c[ref]'
  after: '        c[lam], c[turb] = 1.0 / math.sqrt(c[ref]), 1.0 / c[ref]'
  effect: a metering edge within 1 kPa of its drop passes 30 times its flow (the laminar line
    no longer meets the sqrt law)
  tests:
  - tests/test_rig_model.py::test_the_rig_right_hand_side_is_its_equations_within_a_few_ulps
- name: rig-isothermal-air-denominator-without-the-air
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/dynamics.py
  before: '    iso = p * p + air_fraction * ATMOSPHERE_PA * beta_oil_pa'
  after: '    iso = p * p + ATMOSPHERE_PA * beta_oil_pa'
  effect: the entrained air softens the oil as if the chambers were all air
  tests:
  - tests/test_rig_model.py::test_entrained_air_softens_the_oil_at_low_pressure_only
  - tests/test_rig_model.py::test_the_rig_right_hand_side_is_its_equations_within_a_few_ulps
- name: fit-blas-threads-unlimited
  area: identification
  file: ehs_identification/ehs_identification/fit.py
  before: '    with threadpool_limits(limits=1, user_api=''blas''):'
  after: '    with threadpool_limits(limits=None, user_api=''blas''):'
  effect: OpenBLAS's idle threads spin on the cores the fit's simulations need; a 10 s rig fit
    takes twice as long
  tests:
  - tests/test_identification.py::test_without_noise_the_fit_recovers_the_hidden_values_exactly
- name: forked-node-keeps-the-servers-alive-pipe
  area: graph processes
  file: ehs_episodes/ehs_episodes/forked.py
  before: '        os.close(server._forkserver_alive_fd)'
  after: '        pass'
  effect: a tuner killed with SIGKILL leaves its graph's nodes running (the forkserver lives on
    while they hold its pipe), and a resumed session finds a second plant on its topics
  tests:
  - tests/test_forked.py::test_no_forked_node_outlives_the_process_that_started_it
- name: forked-node-without-parent-death-signal
  area: graph processes
  file: ehs_episodes/ehs_episodes/forked.py
  before: '    die_with_parent()'
  after: '    pass'
  effect: the nodes outlive the forkserver, and with it the tuner that started them
  tests:
  - tests/test_forked.py::test_no_forked_node_outlives_the_process_that_started_it
- name: forked-node-in-its-parents-session
  area: graph processes
  file: ehs_episodes/ehs_episodes/forked.py
  before: '    os.setsid()'
  after: '    pass'
  effect: the graph's stop (killpg of each node) signals the wrong process group; Ctrl-C at the
    terminal reaches the nodes before the runner has put the valve at 0 V
  tests:
  - tests/test_forked.py::test_a_forked_node_leads_its_own_session_and_dies_by_the_signal_sent
- name: fused-echo-counted-as-repeat
  area: rig protocol
  file: ehs_rig/ehs_rig/rig_node.py
  before: "        self.counts['commands_echoed'] += 1"
  after: "        self.counts['commands_repeated'] += 1"
  effect: a fused loop reports every command it sent as a controller repeating itself
  tests:
  - tests/test_compiled.py::test_a_compiled_episode_is_the_twins_to_the_last_bit
- name: forked-child-stays-daemonic
  area: graph processes
  file: ehs_episodes/ehs_episodes/forked.py
  before: '    multiprocessing.current_process().daemon = False'
  after: '    pass'
  effect: a forked CLI starts its graph's nodes as fresh interpreters, and its Dask workers
    fail (a daemonic process may not have children)
  tests:
  - tests/test_forked.py::test_an_entry_point_forked_with_stderr_apart_is_a_process_that_may_start_its_own
- name: forked-stderr-with-stdout
  area: graph processes
  file: ehs_episodes/ehs_episodes/forked.py
  before: '    for path, targets in ((log_path, (1,) if err_path else (1, 2)), (err_path, (2,))):'
  after: '    for path, targets in ((log_path, (1, 2)), (err_path, ())):'
  effect: a forked CLI's error messages land in its stdout, where no test of a refusal looks
  tests:
  - tests/test_forked.py::test_an_entry_point_forked_with_stderr_apart_is_a_process_that_may_start_its_own
- name: failed-episode-bag-waits-for-the-planned-samples
  area: bag writing
  file: ehs_episodes/ehs_episodes/graph.py
  before: '            counts, complete = self._stop_recording(status.samples, force=False,'
  after: '            counts, complete = self._stop_recording(n, force=False,'
  effect: every failed episode waits for samples that never come, then closes its bag forced
    and marked incomplete
  tests:
  - tests/test_graph.py::test_a_diverging_candidate_ends_the_same_way_in_the_graph_and_the_twin
- name: bag-never-settles
  area: bag writing
  file: ehs_episodes/ehs_episodes/graph.py
  before: '            elif settle_s is not None and now() - moved >= settle_s:'
  after: '            elif False:'
  effect: an episode whose node died waits 10 s for that node's samples before the next one
  tests:
  - tests/test_nodes.py::test_a_failed_episodes_bag_closes_once_its_per_sample_counts_stop_moving
- name: bag-settles-on-every-topic
  area: bag writing
  file: ehs_episodes/ehs_episodes/graph.py
  before: '                          if t in topics.PER_SAMPLE_TOPICS]  # (diagnostics go on)'
  after: '                          ]  # (diagnostics go on)'
  effect: the diagnostics' messages keep the bag from settling, and a failed episode waits 10 s
  tests:
  - tests/test_nodes.py::test_a_failed_episodes_bag_closes_once_its_per_sample_counts_stop_moving
- name: failed-episode-bag-always-complete
  area: bag writing
  file: ehs_episodes/ehs_episodes/graph.py
  before: '                             bag_complete=complete)'
  after: '                             bag_complete=True)'
  effect: a failed episode whose node died reports a bag that holds every sample
  tests:
  - tests/test_graph.py::test_silent_controller_is_named_and_nothing_hangs
- name: resume-forgets-the-partial-iteration
  area: session checks
  file: ehs_pso_tuner/ehs_pso_tuner/session.py
  before: '            results: dict[int, float] = {p: e.fitness for (i, p), e in partial.items()
    if i == it}'
  after: '            results: dict[int, float] = {}'
  effect: a session killed mid-iteration cannot be resumed (the logged candidates of that
    iteration have no fitness)
  tests:
  - tests/test_tuning.py::test_resume_after_sigkill_mid_episode
- name: resume-runs-the-logged-again
  area: session checks
  file: ehs_pso_tuner/ehs_pso_tuner/session.py
  before: '                    for k, p in enumerate(p for p in range(n) if (it, p) not in logged)]'
  after: '                    for k, p in enumerate(p for p in range(n))]'
  effect: a resumed session runs again the episodes it had logged before the kill
  tests:
  - tests/test_tuning.py::test_resume_after_sigkill_mid_episode
  - tests/test_tuning.py::test_a_killed_tuner_leaves_every_log_line_whole
- name: batch-samples-with-numbas-runtime
  area: batched twin
  file: ehs_episodes/ehs_episodes/twin_batch.py
  before: '@njit_no_runtime(cache=True)'
  after: '@njit(cache=True)'
  effect: every array a batch's sample binds takes and drops an atomic reference count again, and a rig batch runs at half the speed with no result changed
  tests:
  - tests/test_twin_batch.py::test_the_batchs_samples_and_the_plant_step_compile_without_numbas_runtime
- name: plant-step-with-numbas-runtime
  area: plant
  file: ehs_plant_sim/ehs_plant_sim/dynamics.py
  before: '@njit_no_runtime(cache=True, error_model=''numpy'')'
  after: '@njit(cache=True, error_model=''numpy'')'
  effect: each rk4_lanes call takes and drops 17 atomic references to its arguments again, a cost no result shows
  tests:
  - tests/test_twin_batch.py::test_the_batchs_samples_and_the_plant_step_compile_without_numbas_runtime
- name: continuous-noise-not-refilled
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '            self.inputs.noise[0, index] = self._noise.rows(k1 - k0)'
  after: '            self._noise.rows(k1 - k0)'
  effect: a continuous episode's sensor noise repeats the first table's once the tables wrap
  tests:
  - tests/test_rt_loop.py::test_a_continuous_episode_is_the_twins_for_as_long_as_it_runs
- name: continuous-tables-never-starve
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '    if k >= ctl[Word.FILLED]:'
  after: '    if False:'
  effect: a continuous loop whose tables Python stopped filling reads old rows as new ones and runs on
  tests:
  - tests/test_rt_loop.py::test_a_continuous_episode_whose_tables_nobody_fills_ends_at_0_v
- name: reference-slot-not-taken
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '        inp.ref_index[0] = int(p[_P_REF_SLOT])'
  after: '        pass'
  effect: a reference set mid-episode never reaches the law (the gains of its set do)
  tests:
  - tests/test_rt_loop.py::test_a_reference_and_gains_changed_mid_episode_land_whole_at_one_sample
- name: finite-episode-without-last-sample
  area: twin batch
  file: ehs_episodes/ehs_episodes/twin_batch.py
  before: '    packed.last_sample[:] = n - 1'
  after: '    packed.last_sample[:] = -1'
  effect: an episode of known length runs past its end in the realtime loop (its tables run out)
  tests:
  - tests/test_rt_loop.py::test_the_loop_gives_the_twins_numbers
- name: noise-row-by-sample-not-table-row
  area: twin batch
  file: ehs_episodes/ehs_episodes/twin_batch.py
  before: '        readings = _measure(x[j], c[j], plant_int[b], noise[noise_index[b], kt], adc[b],'
  after: '        readings = _measure(x[j], c[j], plant_int[b], noise[noise_index[b], k % 64], adc[b],'
  effect: a continuous episode reads its noise from the wrong row of the ring once the tables wrap
  tests:
  - tests/test_rt_loop.py::test_a_continuous_episode_is_the_twins_for_as_long_as_it_runs
- name: continuous-keeps-every-row
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '        while self.continuous and self._kept - len(self._rows[0]) >= len(self.inputs.t_s):'
  after: '        while False:'
  effect: a continuous episode keeps every row it ever took (a gigabyte an hour at 1 kHz)
  tests:
  - tests/test_rt_loop.py::test_a_continuous_episode_is_the_twins_for_as_long_as_it_runs
- name: compiled-reference-refused-mid-episode
  area: compiled deployment
  file: ehs_episodes/ehs_episodes/compiled.py
  before: '                reference=current.reference) == current:'
  after: '                reference=candidate.reference) == current:'
  effect: a reference set mid-episode in the compiled deployment is refused
  tests:
  - tests/test_compiled.py::test_gains_set_mid_episode_land_whole_at_one_sample
- name: compiled-mode-not-sent
  area: compiled deployment
  file: ehs_episodes/ehs_episodes/compiled.py
  before: '                                               self._observer.records()[2].mode))'
  after: '                                               None))'
  effect: a mode set mid-episode in the compiled deployment is accepted by the observer node but never reaches the loop
  tests:
  - tests/test_compiled.py::test_gains_set_mid_episode_land_whole_at_one_sample
- name: mode-switch-without-start-from
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '    if k > 0 and out.last[0, LAST_VALID] != 0.0:  # (start_from: the last state)'
  after: '    if False:'
  effect: a Kalman or an ESO switched on mid-episode starts from rest, not from the last state (a transient the observer node would not make)
  tests:
  - tests/test_rt_loop.py::test_a_mode_changed_mid_episode_switches_as_the_observer_node_does
- name: bridge-loop-tables-not-rings
  area: bridge loop
  file: ehs_episodes/ehs_episodes/rt_bridge.py
  before: '        kt = table_row(ctl, ts, k, len(inp.t_s))'
  after: '        kt = min(k, len(inp.t_s) - 1)'
  effect: a continuous bridge episode reads the tables' last row again and again once it is past their length
  tests:
  - tests/test_rt_bridge.py::test_a_continuous_episode_answers_with_the_twins_numbers_past_its_tables
- name: fill-skips-the-pending-reference
  area: realtime loop
  file: ehs_episodes/ehs_episodes/rt_loop.py
  before: '            live.add(int(self.params[ctl[Word.PARAM_SEQ] % 2, _P_REF_SLOT]))'
  after: '            pass'
  effect: a reference handed over but not taken yet is not topped up, so the loop reads stale rows of it once it takes the set
  tests:
  - tests/test_rt_loop.py::test_a_reference_and_gains_changed_mid_episode_land_whole_at_one_sample
- name: nice-process-group-left-equal
  area: scheduling
  file: ehs_common/ehs_common/scheduling.py
  before: '            nice_own_autogroup(nice)'
  after: '            pass'
  effect: the recorder at EHS_NICE=10 weighs as much as the loop's process (autogroups weigh each session as one)
  tests:
  - tests/test_scheduling.py::test_a_nice_process_leading_its_own_session_makes_its_session_group_nice
- name: nice-shared-session-group
  area: scheduling
  file: ehs_common/ehs_common/scheduling.py
  before: '    if os.getsid(0) != os.getpid() or not AUTOGROUP.exists():'
  after: '    if not AUTOGROUP.exists():'
  effect: a nice process started from a terminal makes the whole terminal session's group nice
  tests:
  - tests/test_scheduling.py::test_a_nice_process_in_a_shared_session_leaves_the_sessions_group_alone
- name: nice-group-rate-limit-not-retried
  area: scheduling
  file: ehs_common/ehs_common/scheduling.py
  before: '    for attempt in range(AUTOGROUP_TRIES):'
  after: '    for attempt in range(1):'
  effect: a recorder started within 0.1 s of another by an unprivileged user keeps its group at nice 0 (EAGAIN)
  tests:
  - tests/test_scheduling.py::test_a_group_nice_the_kernels_rate_limit_refuses_is_tried_again
- name: paced-noise-row-reread
  area: simulated device
  file: ehs_plant_sim/ehs_plant_sim/paced_device.py
  before: '        w[W.NOISE_AT] += 1'
  after: '        pass'
  effect: the compiled device adds the same noise row to every reading
  tests:
  - tests/test_paced_device.py::test_the_compiled_device_reads_what_the_simulator_reads_for_the_voltages_it_applied
- name: paced-fault-noise-not-restarted
  area: simulated device
  file: ehs_plant_sim/ehs_plant_sim/paced_device.py
  before: '        w[W.FRESH_NOISE] = 1'
  after: '        pass'
  effect: after a plant fault the compiled device's noise goes on where it was, not anew from its seed as the simulator's reset starts it
  tests:
  - tests/test_paced_device.py::test_the_compiled_device_reads_what_the_simulator_reads_for_the_voltages_it_applied
- name: paced-tick-before-rest
  area: simulated device
  file: ehs_plant_sim/ehs_plant_sim/paced_device.py
  before: '                return Pause.REST.value  # (this period''s tick follows, after the rest)'
  after: '                pass'
  effect: the compiled device acknowledges a RESET with a reading of the rig before it came to rest
  tests:
  - tests/test_paced_device.py::test_the_compiled_device_reads_what_the_simulator_reads_for_the_voltages_it_applied
- name: paced-events-dropped
  area: simulated device
  file: ehs_plant_sim/ehs_plant_sim/paced_device.py
  before: '        w[W.EVENTS] |= ehs_device_take_events(dev)'
  after: '        ehs_device_take_events(dev)'
  effect: the compiled device's watchdog puts the valve at 0 V without saying so (no on_zero, no log line for the fault drills)
  tests:
  - tests/test_paced_device.py::test_the_compiled_device_reads_what_the_simulator_reads_for_the_voltages_it_applied
- name: paced-noise-not-refilled
  area: simulated device
  file: ehs_plant_sim/ehs_plant_sim/paced_device.py
  before: '                self._refill_noise()'
  after: '                w[W.NOISE_AT] = 0'
  effect: the compiled device adds its first block of noise rows again and again
  tests:
  - tests/test_paced_device.py::test_the_compiled_device_reads_what_the_simulator_reads_for_the_voltages_it_applied
