"""What one soak event records, and the times and limits its checks allow."""

from __future__ import annotations

import dataclasses

from hydraulic_arc.core.safety import Fault

#: Scenario, control law and sample period of the soak (what ``demo --mode realtime`` runs:
#: two processes on a small machine hold 2 ms).
SCENARIO, CONTROLLER, PERIOD_S = 'sine', 'arcv', 0.002
#: Allowance for a message to reach the soak through DDS on a loaded shared machine (s).
TRANSPORT_S = 0.1
#: Time allowed after the sensor timeout for the 0 V it brings (the controller's watchdog
#: ticks every 10 ms; controller_node.WATCHDOG_PERIOD_S).
WATCHDOG_S = 0.02
#: Time the controller may take to see a new publisher in the graph: its graph check period
#: (controller_node.GRAPH_CHECK_S) plus localhost discovery.
FOREIGN_DETECT_S = 0.5 + 0.5
#: After a reset the axis is moved back to 0 rad first when it is further off than this
#: (move_home), waiting at most HOME_TIMEOUT_S.
HOME_TOLERANCE_RAD, HOME_TIMEOUT_S = 0.05, 15.0
#: Most samples of one bad stamp (stamp event), see inject_stamp.
STAMP_TRIES = 5
#: How long the soak waits for an expected fault before it gives up on it (s).
DETECT_WAIT_S = 2.0
#: A fault is held this long (0 V checked) before the reset.
HOLD_S = 0.3
#: Tracking must be back within this long after a reset, for TRACKED_S without a break.
RECOVERY_S, TRACKED_S = 4.0, 0.5
#: Clean tracking between two events (s), drawn uniformly.
GAP_S = (0.3, 1.5)
#: The resident-memory check: growth allowed from the warm-up sample to the end (MiB). The
#: controller's bounded buffers (loop statistics, DDS histories of keep-last 10000) fill
#: in the first tens of seconds; the warm-up is min(RSS_WARMUP_S, a third of the run).
RSS_GROWTH_LIMIT_MIB, RSS_WARMUP_S, RSS_PERIOD_S = 8.0, 60.0, 2.0
#: Samples and commands kept for the analysis of the running event (40 s at 500 Hz).
HISTORY = 20000
#: What the foreign commander sends: -0.0 V. The controller never sends it (its value is
#: valve_offset + gain·u with a +0.0 offset, and +0.0 + -0.0 is +0.0 in IEEE arithmetic).
FOREIGN_VALUE = -0.0
#: Lifecycle transition ids (lifecycle_msgs/msg/Transition).
CONFIGURE, CLEANUP, ACTIVATE, DEACTIVATE = 1, 2, 3, 4
#: Injected samples are stamped this far ahead of the system clock (the simulator's stamps
#: are the system time of the sample): publishing three messages can take milliseconds on a
#: loaded machine, and a newer simulator sample answered first would make the injected one
#: an out-of-order sample, dropped instead of answered. Well inside safety.stamp_window_s.
LEAD_NS = 20_000_000
#: Fault bits of controller_state (hydraulic_arc.core.safety.Fault).
SOFT_LIMIT_BIT = int(Fault.SOFT_LIMIT)
#: Faults a starved machine causes without any injection, and the gap in the stamps of the
#: answered samples that shows the starvation (as a multiple of the fault's own limit, a
#: parameter of the controller, or of the sample period): sensor timeout (the simulator
#: very late: a gap of half the timeout), overrun (the controller skipped samples: half its
#: limit), following error (commands late: 10 sample periods within the second before),
#: sample period mismatch (ticks late: 2 periods), a stamp step forward (one sample
#: delivered late, the next on time: a step of the whole stamp window), sample stale
#: (measured by the controller itself: no gap needed). Looked up by name: a bit the
#: controller does not have is left out.
LOAD_EVIDENCE = {'SENSOR_TIMEOUT': ('safety.sensor_timeout_s', 0.5),
                 'OVERRUN': ('safety.max_overrun_s', 0.5),
                 'FOLLOWING_ERROR': ('control.sample_period_s', 10.0),
                 'SAMPLE_PERIOD_MISMATCH': ('control.sample_period_s', 2.0),
                 'STAMP_IMPLAUSIBLE': ('safety.stamp_window_s', 1.0),
                 'SAMPLE_STALE': (None, 0.0)}
LOAD_FAULTS = sum(int(getattr(Fault, name, 0)) for name in LOAD_EVIDENCE)
#: Load faults on the way back from an event are reset again, at most this often.
MAX_LOAD_RESETS = 2
#: How far back from a fault the soak looks for the gap that shows the load (s).
LOAD_LOOKBACK_S = 1.0


@dataclasses.dataclass
class Event:
    """One injected abuse and what the checks found."""

    kind: str
    variant: str
    t_s: float                      #: start, seconds since the soak started
    expect: str                     #: fault bit name, or what must happen without a fault
    limit_s: float | None = None    #: documented time to 0 V (with TRANSPORT_S); None: no 0 V
    detected: bool = False
    time_to_zero_s: float | None = None
    zero_in_time: bool | None = None
    recovered: bool = False
    recovery_s: float | None = None
    load_resets: int = 0            #: resets of load faults on the way back (check_recovery)
    unexpected_bits: int = 0        #: kind 'unexpected': the fault bits seen
    load_evidence: str = ''         #: kind 'unexpected': why the machine's load caused it
    #: kind 'stall': system times (ns) of SIGSTOP and of the restore, for the bag's timing
    wall_stop_ns: int | None = None
    wall_restore_ns: int | None = None
    live_time_to_zero_s: float | None = None  #: kind 'stall': as the soak received it
    detail: str = ''

    @property
    def ok(self) -> bool:
        """Return True when every check of this event passed.

        A fault no injection caused (kind 'unexpected') passes only with the evidence of
        the machine's load that caused it (:data:`LOAD_EVIDENCE`).
        """
        if self.kind == 'unexpected' and not self.load_evidence:
            return False
        return (self.detected and self.recovered
                and (self.limit_s is None or bool(self.zero_in_time)))


#: The kinds of injected event, in the order of the injectors' table (injectors.INJECTORS);
#: the events the soak records on its own are 'start' and 'unexpected'.
INJECTED_KINDS = ('nan', 'stall', 'stamp', 'corrupt', 'lifecycle', 'params', 'foreign')
