"""The ``soak`` verb: the axis in real time for M minutes under a seeded fault injector.

``python -m hydraulic_arc soak [--minutes M] [--seed K] [--json FILE]`` starts
``actuator_sim_node`` (real time, 2 ms), ``controller_node`` (configured, activated, the
``sine`` scenario started with ``~/start_scenario``) and ``recorder_node`` as processes of
their own (:func:`hydraulic_arc.tools.demo.node_commands`; each in its own process group on
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the soak's ``ROS_DOMAIN_ID``, all killed on
exit and on Ctrl-C). Between stretches of clean tracking of random length it injects, at
random, the abuses below (:data:`INJECTORS`, one function each; numpy
``Generator(seed)`` draws the kind, the variant and the times; every kind comes once in a
shuffled first round, then at random; the run goes on past M minutes until that first
round is through):

==========  ==========================================================================
nan         1-5 complete samples with NaN or ±inf on one sensor topic
stall       the simulator stopped (SIGSTOP) for 0.4-1.2 s: no sensor samples at all
stamp       one complete sample stamped 1 h ahead, 0.5-30 s back, at 1970 + 1 s, a
            0.5-5 s clock step ahead, or with ``nanosec = 0xffffffff``
corrupt     1-5 malformed CDR messages on ``angle`` or ``load_pressure``: truncated,
            a sequence count of 0xffffffff, encapsulation byte 0x03, first byte 0x7f
lifecycle   invalid ``change_state`` requests: configure / activate / cleanup while active,
            an unknown id, deactivate twice (then activate again)
params      parameter changes: valid ones (applied, then restored) and invalid ones
            (out of range, NaN, wrong type, a relation broken, read-only)
foreign     a second publisher on ``valve_command`` (sending -0.0: no force on the plant,
            and bytes the controller never sends, so its messages are told apart)
==========  ==========================================================================

After each event it resets the faults it caused (``~/reset_fault``, retried while the cause
lasts; deactivate/activate where a reset cannot clear it), starts the scenario again and
checks:

- **no bad output**: every ``valve_command`` of the controller and every ``u`` of
  ``controller_state`` finite and within ``control.command_limit_v``, all run long;
- **detected**: the fault bit the event must latch (or, without a fault: the corrupt
  messages counted in /diagnostics, the invalid requests refused with the node alive,
  the valid parameters applied and the invalid ones rejected with the old value kept);
- **0 V in time**: from the injection to the first ``valve_command`` of 0 V after which every
  one is 0 V until the reset, within the documented reaction (:data:`INJECTORS`) plus
  :data:`TRANSPORT_S`; for a faulty sample, the answer to that very sample is 0 V;
- **recovered**: tracking back (no fault bit, |e| within the following-error limit for
  :data:`TRACKED_S`) within :data:`RECOVERY_S` of the reset;
- **bag complete**: per topic the soak subscribes to, the messages it received and those in
  the MCAP (read back with the ``mcap`` reader) whose publish time lies between the first
  and the last it received are the same number;
- **memory flat**: the controller's resident memory (psutil, else /proc) grows by at most
  :data:`RSS_GROWTH_LIMIT_MIB` from :data:`RSS_WARMUP_S` to the end.

It prints a table (events by kind, detected, time to 0 V p50/p99, recoveries, RSS) and with
``--json FILE`` writes the whole report. Exit status 0 when every check passed, 1 when one
failed, 2 on bad input.

The package, one concern a file: :mod:`.event` (what one event records and the times the
checks allow), :mod:`.processes` (the node processes), :mod:`.harness` (the soak's own node:
observation and services), :mod:`.injectors` (one function per abuse, and the schedule),
:mod:`.checks` (the checks of one event and of the run), :mod:`.report` (the summary and
the table) and :mod:`.cli` (the run and the verb).
"""

from hydraulic_arc.tools.soak.cli import add_arguments, run, run_soak
from hydraulic_arc.tools.soak.event import GAP_S, Event
from hydraulic_arc.tools.soak.harness import Soak, sensor_messages
from hydraulic_arc.tools.soak.injectors import INJECTORS, corrupt_messages, schedule

__all__ = ['GAP_S', 'INJECTORS', 'Event', 'Soak', 'add_arguments', 'corrupt_messages', 'run',
           'run_soak', 'schedule', 'sensor_messages']
