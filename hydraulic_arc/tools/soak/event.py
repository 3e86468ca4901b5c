"""What one soak event records, and the times and limits its checks allow."""

from __future__ import annotations

import dataclasses

#: Scenario, control law and sample period of the soak (what ``demo --mode realtime`` runs:
#: two processes on a 2-core machine hold 2 ms).
SCENARIO, CONTROLLER, PERIOD_S = 'sine', 'arcv', 0.002
#: Allowance for a message to reach the soak through DDS on a loaded shared machine (s).
TRANSPORT_S = 0.1
#: Period of the controller's watchdog timer (controller_node), which sends the 0 V of a
#: sensor timeout.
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
SOFT_LIMIT_BIT = 8
#: Faults a starved machine causes without any injection: sensor timeout (a simulator tick
#: very late), following error (commands late), sample period mismatch (more than half of
#: 64 simulator ticks late). Reset again on the way back, at most MAX_LOAD_RESETS times.
LOAD_FAULTS, MAX_LOAD_RESETS = 1 | 4 | 32, 2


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
    detail: str = ''

    @property
    def ok(self) -> bool:
        """Return True when every check of this event passed."""
        return (self.detected and self.recovered
                and (self.limit_s is None or bool(self.zero_in_time)))


#: The kinds of injected event, in the order of the injectors' table (injectors.INJECTORS);
#: the events the soak records on its own are 'start' and 'unexpected'.
INJECTED_KINDS = ('nan', 'stall', 'stamp', 'corrupt', 'lifecycle', 'params', 'foreign')
