"""The system's topics and services: names, types and QoS, in one place (no ROS imports).

Nodes, the recorder, the analysis, the documentation and the tests all read
this table; nothing else spells a topic name.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["NODES", "Topic", "TOPICS", "SERVICES", "LOCKSTEP_EDGES", "by_name", "owned_by", "LOCKSTEP_DEPTH", "FCC_DEPTH",
           "RECORDED"]

#: the system's nodes, by their ROS names (each also its package's and its executable's name)
NODES = ("surface_plant", "ha_plant", "eha_plant", "sync_controller")

#: history depth of the lock-step topics: one second at 1 kHz, so a briefly
#: slow subscriber (the recorder) never loses a sample
LOCKSTEP_DEPTH = 1000

#: history depth of /fcc/demand, for the FCC's writer and every reader (controller, recorder): 2.5 s
#: of demands at 2 kHz, so a reader stalled that long loses none (a KEEP_LAST writer drops its
#: oldest unacknowledged sample when its history is full; the controller counts such gaps in seq as lost)
FCC_DEPTH = 5000


@dataclass(frozen=True)
class Topic:
    """A topic of the system.

    ``reliability`` is ``"reliable"`` or ``"best_effort"``, ``durability``
    ``"volatile"`` or ``"transient_local"``; ``rate`` is per simulated second.
    """

    name: str
    type: str
    publisher: str
    rate: str
    description: str
    reliability: str = "reliable"
    # transient_local: a subscriber that matches a moment late (discovery races at start) still gets
    # the first samples, so the lock-step can never wait for a message that was sent before it matched
    durability: str = "transient_local"
    depth: int = LOCKSTEP_DEPTH
    sequenced: bool = True  # carries a seq field incremented by one per message
    deadline: float = 0.0   # offered/requested DDS deadline [s of wall-clock time]; 0: none
    lease: float = 0.0      # DDS liveliness lease (automatic) [s]; 0: none

    @property
    def publishers(self) -> tuple[str, ...]:
        """Every node that may publish on the topic (one endpoint each); any other publisher is foreign."""
        return (self.publisher,)

    @property
    def type_module(self) -> tuple[str, str]:
        """``("interfaces.msg", "ActuatorState")`` for ``"interfaces/msg/ActuatorState"``."""
        pkg, sub, cls = self.type.split("/")
        return f"{pkg}.{sub}", cls


TOPICS: tuple[Topic, ...] = (
    Topic("/clock", "rosgraph_msgs/msg/Clock", "surface_plant", "once per exchange step",
          "simulation time for FCCs and tools (use_sim_time); the system's nodes take it from the stamps",
          sequenced=False),
    Topic("/ha/state", "interfaces/msg/ActuatorState", "surface_plant", "once per exchange step",
          "HA rod position, velocity, load pressure, force, applied current (from ha_plant's output map, or the "
          "stand-in's)", deadline=0.25, lease=1.0),
    Topic("/eha/state", "interfaces/msg/ActuatorState", "surface_plant", "once per exchange step",
          "EHA rod position, velocity, load pressure, force, applied voltage, motor speed and current (from "
          "eha_plant's output map, or the stand-in's)", deadline=0.25, lease=1.0),
    Topic("/surface/state", "interfaces/msg/SurfaceState", "surface_plant", "once per exchange step",
          "surface position, velocity, acceleration, load, both forces and the force fighting"),
    Topic("/surface/load", "interfaces/msg/Load", "surface_plant", "once per exchange step",
          "air load held over the coming step"),
    Topic("/actuators/command", "interfaces/msg/ActuatorCommand", "sync_controller", "once per control period",
          "HA servo current and EHA motor voltage held over the step"),
    Topic("/controller/state", "interfaces/msg/ControllerState", "sync_controller", "once per control period",
          "demand, reference trajectory and every controller component"),
    Topic("/ha/interface_map", "interfaces/msg/InterfaceMap", "ha_plant", "once per exchange step",
          "coupling: HA force at the step's nodes and HA state at the step's end as affine maps of surface "
          "position and command"),
    Topic("/eha/interface_map", "interfaces/msg/InterfaceMap", "eha_plant", "once per exchange step",
          "coupling: EHA force and state maps"),
    Topic("/surface/interface_trajectory", "interfaces/msg/InterfaceTrajectory", "surface_plant",
          "once per exchange step", "coupling: solved surface positions at the step's nodes"),
    Topic("/sim/status", "interfaces/msg/SimStatus", "surface_plant", "1 Hz wall clock and on change",
          "run state, pacing, real-time factor and lag", durability="transient_local", depth=10, sequenced=False),
    Topic("/controller/status", "interfaces/msg/ControllerStatus", "sync_controller", "1 Hz wall clock and on change",
          "controller, operating mode and why, FCC state and sender, accepted/rejected/lost demands, actuator health",
          depth=10, sequenced=False),
    Topic("/faults", "interfaces/msg/FaultEvent", "any node", "on event",
          "injected or detected faults and mode changes", depth=100, sequenced=False),
    Topic("/recorder/status", "std_msgs/msg/String", "recorder", "when a subscription's match count changes",
          "JSON: publishers matched per recorded topic, bag path, message count (runners wait on it)",
          depth=1, sequenced=False),
    Topic("/fcc/demand", "interfaces/msg/Demand", "external FCC", "any (tested: 2000 per second), used once per "
          "control period", "position demand X_r from a flight-control computer", durability="volatile",
          depth=FCC_DEPTH),
    Topic("/run/verdict", "interfaces/msg/RunVerdict", "runner", "once, when the run is over",
          "the run's verdict (nominal, degraded, invalid, failed) with every reason; recorded in the bag",
          depth=1, sequenced=False),
)

#: who must be connected to what before a run can start: (topic, "pub" or "sub", node)
LOCKSTEP_EDGES: tuple[tuple[str, str, str], ...] = (
    ("/ha/state", "sub", "sync_controller"), ("/eha/state", "sub", "sync_controller"),
    ("/surface/state", "sub", "sync_controller"),
    ("/actuators/command", "sub", "ha_plant"), ("/actuators/command", "sub", "eha_plant"),
    ("/actuators/command", "sub", "surface_plant"), ("/actuators/command", "pub", "sync_controller"),
    ("/surface/interface_trajectory", "sub", "ha_plant"), ("/surface/interface_trajectory", "sub", "eha_plant"),
    ("/ha/interface_map", "pub", "ha_plant"), ("/eha/interface_map", "pub", "eha_plant"),
    ("/ha/interface_map", "sub", "surface_plant"), ("/eha/interface_map", "sub", "surface_plant"),
)

#: the system's traffic, which the recorder records by default (everything but its own status)
RECORDED: tuple[Topic, ...] = tuple(t for t in TOPICS if t.publisher != "recorder")

SERVICES = {
    "/sim/start": ("interfaces/srv/Start", "surface_plant", "start the lock-step run once every peer is connected"),
    "/sim/stop": ("std_srvs/srv/Trigger", "surface_plant",
                  "stop the running run (state FINISHED); fails with 'not running' otherwise"),
    "/sim/reset": ("std_srvs/srv/Trigger", "surface_plant",
                   "back to WAITING: the next /sim/start begins a new run at t = 0"),
    "/controller/select": ("interfaces/srv/SelectController", "sync_controller",
                           "select the control strategy; the switch is bumpless"),
    "/controller/set_mode": ("interfaces/srv/SetMode", "sync_controller",
                             "set the operating mode (active/active, or one actuator passive)"),
    "/recorder/finish": ("std_srvs/srv/Trigger", "recorder",
                         "finish the recording as SIGINT does (answered before the bag is closed; the last "
                         "/recorder/status says when it is, `finalised`): how a runner ends a recorder it did not "
                         "start (run --record-external)"),
}


def owned_by(node: str) -> tuple[Topic, ...]:
    """The topics ``node`` is the publisher of: it watches them for other publishers (run integrity)."""
    return tuple(t for t in TOPICS if t.publisher == node)


def by_name(name: str) -> Topic:
    """The :class:`Topic` called ``name``."""
    for t in TOPICS:
        if t.name == name:
            return t
    raise KeyError(f"unknown topic {name!r}; known: {', '.join(t.name for t in TOPICS)}")
