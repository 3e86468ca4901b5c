"""A UDP drive: one binary datagram per cycle each way, and the interface that talks to it.

This is the example a rig engineer copies for a real drive on a fieldbus. The device
(:mod:`hydraulic_arc.hardware.udp_device`, or a real one) samples the axis on its own
clock, on the grid n·T_s of CLOCK_MONOTONIC, and sends each sample to the host that last
sent it a command; it applies the newest command at its next sample (one sample of
transport delay, as a cyclic fieldbus has) and zeroes its valve by itself when commands stop
for longer than its watchdog time or the command's enable flag is off.

The datagrams, little-endian:

- sample (device → controller), :data:`SAMPLE` ``<4sIIqddddd``, 60 bytes: ``b'HAS1'``,
  sequence number, status bits (:data:`STATUS_WATCHDOG`: the device's watchdog has zeroed the
  valve), stamp (ns, the device's system time at sampling), θ (rad), θ̇ (rad/s), P_L, P_A,
  P_B (Pa);
- command (controller → device), :data:`COMMAND` ``<4sIIqd``, 28 bytes: ``b'HAC1'``,
  sequence number, flags (:data:`FLAG_ENABLE`: the controller is active and unfaulted), the
  stamp of the sample it answers (0: none yet), the valve command (V).

:class:`UdpAxis` (``hardware:=hydraulic_arc.hardware.udp:UdpAxis``) reads without waiting:
it takes every datagram that has arrived and keeps the newest, and answers None when none
came. Its cycles sit half a period after the device's (:attr:`UdpAxis.cycle_phase`, as an
EtherCAT master shifts its cycle against the slaves' sync signal), so a sample sent on time
is always there when the controller reads.

``hardware_params``: ``device_host`` (127.0.0.1), ``device_port`` (required),
``local_port`` (0: any), ``pressures`` (``load`` or ``chambers``).
"""

from __future__ import annotations

import select
import socket
import struct
from typing import Any, Mapping

from hydraulic_arc.core.params import ConfigError
from hydraulic_arc.hardware.interface import HardwareInterface

SAMPLE = struct.Struct('<4sIIqddddd')
COMMAND = struct.Struct('<4sIIqd')
SAMPLE_MAGIC, COMMAND_MAGIC = b'HAS1', b'HAC1'
STATUS_WATCHDOG = 1
FLAG_ENABLE = 1

DEFAULTS = {'device_host': '127.0.0.1', 'device_port': 0, 'local_port': 0,
            'pressures': 'load', 'sample_period_s': 0.0}


class UdpAxis(HardwareInterface):
    """The controller's side of the UDP drive."""

    #: Cycles half a period after the device's sampling grid.
    cycle_phase = 0.5

    def __init__(self, params: Mapping[str, Any]) -> None:
        super().__init__(params)
        unknown = sorted(set(params) - set(DEFAULTS))
        if unknown:
            raise ConfigError(f"unknown hardware_params {', '.join(unknown)} "
                              f"(known: {', '.join(sorted(DEFAULTS))})")
        opts = {**DEFAULTS, **params}
        port = int(opts['device_port'])
        if not 0 < port < 65536:
            raise ConfigError(f'hardware_params.device_port must lie in 1..65535, got {port}')
        if opts['pressures'] not in ('load', 'chambers'):
            raise ConfigError(f"pressures must be 'load' or 'chambers', got "
                              f"{opts['pressures']!r}")
        self.device = (str(opts['device_host']), port)
        self.local_port = int(opts['local_port'])
        self.chambers = opts['pressures'] == 'chambers'
        self.sock: socket.socket | None = None
        self._rx = bytearray(256)
        self._tx = bytearray(COMMAND.size)
        self._seq = 0
        self._stamp = 0
        self._last_seq: int | None = None
        #: Counts: datagrams taken, superseded in one read, malformed, device watchdog seen.
        self.received = 0
        self.superseded = 0
        self.malformed = 0
        self.device_watchdog = False
        self.enable = False

    def activate(self) -> None:
        """Open the socket and announce this host to the device (a 0 V command)."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(('', self.local_port))
        sock.connect(self.device)       # only the device's datagrams are taken
        sock.setblocking(False)
        self.sock = sock
        self._poll = select.poll()
        self._poll.register(sock, select.POLLIN | select.POLLERR)
        self.write(0.0)

    def read(self, now_ns: int) -> tuple | None:
        """Return the newest sample that arrived since the last read, or None."""
        sock = self.sock
        rx = self._rx
        newest = None
        taken = 0
        # One datagram per cycle is the rule: take it, then ask (poll) whether more came,
        # rather than a recv on an empty socket, which raises (dearer than the question).
        while True:
            try:
                n = sock.recv_into(rx)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                # ICMP "port unreachable" of an earlier send: no device (yet). The
                # sensor timeout judges a device that stays away.
                break
            if n != SAMPLE.size or rx[:4] != SAMPLE_MAGIC:
                self.malformed += 1
            else:
                newest = SAMPLE.unpack_from(rx)
                taken += 1
            if not self._poll.poll(0):
                break
        if newest is None:
            return None
        self.received += taken
        self.superseded += taken - 1
        _, seq, status, stamp, theta, omega, p_l, p_a, p_b = newest
        self._last_seq = seq
        self._stamp = stamp
        self.device_watchdog = bool(status & STATUS_WATCHDOG)
        if self.chambers:
            return stamp, theta, omega, p_a, p_b
        return stamp, theta, omega, p_l

    def write(self, command: float) -> None:
        """Send one command datagram, answering the latest sample."""
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        COMMAND.pack_into(self._tx, 0, COMMAND_MAGIC, self._seq,
                          FLAG_ENABLE if self.enable else 0, self._stamp, command)
        try:
            self.sock.send(self._tx)
        except (BlockingIOError, ConnectionRefusedError):
            pass    # a full socket buffer or no device: the device's watchdog acts

    def deactivate(self) -> None:
        """Send 0 V with the enable flag off, then close the socket."""
        if self.sock is None:
            return
        self.enable = False
        for _ in range(3):          # UDP may drop one; the device's watchdog is the backstop
            self.write(0.0)
        self.sock.close()
        self.sock = None
