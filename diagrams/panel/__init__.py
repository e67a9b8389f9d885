"""The operator's panel: a browser page to jog, home, probe, run programs and watch the points arrive.

``start_panel(scenario, ...)`` starts the live machine (``diagrams.live_machine.SimMachine``:
the twin, or the hardware station with ``hardware=True``), the panel's actions
(``controller.Panel``), its Meshcat drawing (``scene.SceneDrawer``, on the simulator
thread) and its web server (``server.PanelServer``, loopback). ``machine=`` injects an
already started machine object with the same interface. See diagrams/panel/README.md.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class RunningPanel:
    machine: object  # the live machine (SimMachine)
    panel: object  # controller.Panel
    scene: object  # scene.SceneDrawer or None
    server: object  # server.PanelServer
    emulators: object = None  # hw_interface.sim_backends.EmulatorSet when started here
    own_machine: bool = True

    @property
    def url(self) -> str:
        return self.server.url

    def wait_scene(self, timeout: float = 30.0) -> str | None:
        """The Meshcat URL once the simulator thread has created or found it (None: no 3D view)."""
        import time

        end = time.monotonic() + timeout
        while self.scene is not None and self.scene.url is None and not self.scene.error and time.monotonic() < end:
            time.sleep(0.05)
        return None if self.scene is None else self.scene.url

    def _release_on_sim_thread(self, timeout: float = 5.0):
        """Drop the panel's Meshcat on the simulator thread (Drake's Meshcat must be destroyed on the
        thread that made it; the live machine drops its own diagram there when its thread ends)."""
        if self.scene is not None:
            def release():
                self.scene.meshcat = None
            self.machine.call_on_sim_thread(release, timeout)

    def close(self):
        """Stop the stages, the server, the machine (if started here) and the emulators."""
        try:
            self.panel.stop(source="the panel shutting down")
        except Exception:
            pass
        self.server.stop()
        self.panel.close()
        if self.scene is not None:
            self.scene.close()
        self._release_on_sim_thread()
        if self.own_machine:
            self.machine.stop()
        if self.emulators is not None:
            self.emulators.stop()


def start_panel(scenario, *, plant: str | None = None, host: str = "127.0.0.1", port: int = 0,
                hardware: bool = False, urls: dict | None = None, emulate: bool = False, machine=None,
                view: bool = True, client_timeout: float = 3.0, out_dir=None, log=None,
                open_timeout: float = 5.0, home: bool = False) -> RunningPanel:
    """Start the machine, the panel and its server; returns the ``RunningPanel`` (``url``).

    ``view``: draw the 3-D view (on the multibody twin ``scenario.meshcat`` is set so that
    Drake's MeshcatVisualizer shows the plant; elsewhere the panel draws the machine).
    ``hardware``: the hardware station on ``urls`` (or ``scenario.hardware``); ``emulate``:
    sim-backed emulators started here hold the machine behind those devices. ``home``: the
    pre-flight homes unhomed stages first (``measure --home``); emulators then power up unhomed.
    """
    import copy

    from diagrams.live_machine import SimMachine
    from diagrams.panel.controller import Panel
    from diagrams.panel.scene import SceneDrawer
    from diagrams.panel.server import PanelServer

    emu = None
    own = machine is None
    if machine is None:
        sc = copy.deepcopy(scenario)
        kind = plant or sc.plant
        sc.meshcat = bool(view and not (hardware or emulate) and kind == "multibody")
        if emulate:
            from hw_interface.sim_backends import start_emulators

            if urls:
                raise ValueError("emulate starts its own emulators: give no device URLs")
            # without home: a machine homed earlier this power cycle; with it: powered up unhomed
            emu = start_emulators(sc, backed_by_sim=True, homed=not home)
            urls = dict(emu.urls)
            hardware = True
        try:
            if hardware:
                machine = SimMachine(sc, hardware=True, urls=urls, truth=emu.truth if emu is not None else None,
                                     out_dir=out_dir, open_timeout=open_timeout, home=home)
            else:
                machine = SimMachine(sc, plant=plant, realtime=True, out_dir=out_dir)
            machine.start()
        except BaseException:
            if emu is not None:
                emu.stop()
            raise
    panel = Panel(machine, client_timeout=client_timeout, log=log)
    scene = SceneDrawer(machine, panel) if view else None
    if scene is not None and not getattr(machine, "realtime", True):
        machine.wake()  # a machine that runs only while it has work: one chunk, so the view is made
    try:
        server = PanelServer(panel, host=host, port=port).start()
    except OSError:
        panel.close()
        if own:
            machine.stop()
        if emu is not None:
            emu.stop()
        raise
    return RunningPanel(machine=machine, panel=panel, scene=scene, server=server, emulators=emu, own_machine=own)
