"""Bridge from any prs3 policy to the real robot's cards (PCI-1720 DAC, PCL-833 encoder counters).

* :mod:`hw_bridge.ports`: raw I/O ports (``/dev/port``, ``ioperm``, a PCI sysfs resource file)
  and a recording wrapper; :mod:`hw_bridge.cards`: the two cards' drivers at register level;
  :mod:`hw_bridge.comedi`: the PCI-1720 through comedi; :mod:`hw_bridge.access`: one
  description of the cards for every process that opens them;
* :mod:`hw_bridge.emulator`: a register-level emulator of both cards backed by the MuJoCo
  plant; :mod:`hw_bridge.card_server`: the emulator in a process of its own;
* :mod:`hw_bridge.safety`: the safety layer; :mod:`hw_bridge.motion`, :mod:`hw_bridge.rise`,
  :mod:`hw_bridge.stopping`, :mod:`hw_bridge.servo`, :mod:`hw_bridge.observer`: the bridge's
  own motions (off the lower stops, and back onto them on every way out);
* :mod:`hw_bridge.loop`: the 10 ms loop; :mod:`hw_bridge.policy_worker`: the policy behind a
  deadline; :mod:`hw_bridge.heartbeat`, :mod:`hw_bridge.supervisor`: the watchdog outside the
  loop; :mod:`hw_bridge.realtime`: clocks and real-time settings; :mod:`hw_bridge.backends`:
  the drivers on the emulator or on the real cards; :mod:`hw_bridge.cycle_log`,
  :mod:`hw_bridge.log_writer`: the run log, written off the loop;
* :mod:`hw_bridge.ownership`: one owner per card set (a lock per card);
  :mod:`hw_bridge.deploy`: the bridge assembled (what ``prs3 deploy`` runs);
* :mod:`hw_bridge.commission`, :mod:`hw_bridge.hardware_file`: commissioning and its file.

The observation comes from :class:`prs3_env.observation.ObservationBuilder` and the encoder and
DAC conversions from :mod:`prs3_env.robot.sensors`: the same code as in simulation.
"""
