"""The closed sets of choices of the whole system, in one place.

The scenario loader, the wire schema, the processes and the command line validate against these;
each member is also the string (or number) written in TOML files, messages and the summary.
"""

from __future__ import annotations

import enum


class Clock(enum.StrEnum):
    """How the world paces its ticks against the agents' answers (`[world] clock`, `swarm up --clock`)."""

    LOCKSTEP = "lockstep"  # the world waits for every live agent's command each tick (deterministic)
    # lockstep one tick deep: the world steps tick t while the agents solve, from t's states, the
    # commands it flies at t + 1 (deterministic; every command flies one tick after its state)
    PIPELINED = "pipelined"
    REALTIME = "realtime"  # the world paces to the wall clock

    @property
    def stepped(self) -> bool:
        """The world waits for the agents' answers: the run is the same every time."""
        return self is not Clock.REALTIME

    @property
    def answer_lead_ticks(self) -> int:
        """How many ticks after its state an answer flies, when the clock fixes it (realtime: measured)."""
        return 1 if self is Clock.PIPELINED else 0


class ContactKind(enum.StrEnum):
    """What a drone touched (world.physics reports them; the summary's contacts carry the word)."""

    DRONE_DRONE = "drone-drone"
    DRONE_OBSTACLE = "drone-obstacle"
    DRONE_GROUND = "drone-ground"


class ConstraintMode(enum.StrEnum):
    """How the separating planes enter the MPC."""

    SOFT = "soft"  # slack per neighbour per stage, penalised: always feasible
    HARD = "hard"
    NONE = "none"


class MpcController(enum.StrEnum):
    """Which of the paper's controllers flies each drone."""

    OUTPUT = "output"  # output MPC with optimal target selection, tracking the planner's path (Sec. III-C)
    REGULAR = "regular"  # regular MPC to the drone's goal as a fixed target, no path (Sec. III-B)


class ControlInterface(enum.StrEnum):
    """What an agent sends its drone each control tick."""

    MOTORS = "motors"  # four motor speeds (the paper's MPC): the attitude is closed through the bus
    ATTITUDE = "attitude"  # collective thrust, roll, pitch and yaw rate for the drone's own attitude loop


class ObstacleKind(enum.StrEnum):
    """The shape of a scenario's obstacle (`[[world.obstacles]] kind`)."""

    BOX = "box"  # size: [x, y, z] full extents
    SPHERE = "sphere"  # size: [radius]
    CYLINDER = "cylinder"  # size: [radius, height], axis along z


class PlannerAlgorithm(enum.StrEnum):
    """The planner's algorithm for a drone's global path (`[planner] algorithm`)."""

    ASTAR = "astar"
    RRTSTAR = "rrtstar"
    SPACETIME_ASTAR = "spacetime-astar"
    STRAIGHT = "straight"


class PathStatus(enum.StrEnum):
    """A path reply's status."""

    OK = "ok"
    NO_PATH = "no_path"
    OUT_OF_BOUNDS = "out_of_bounds"
    GOAL_IN_OBSTACLE = "goal_in_obstacle"
    START_IN_OBSTACLE = "start_in_obstacle"  # the planners' (the service answers bad_request, saying why)
    TIMEOUT = "timeout"
    BAD_REQUEST = "bad_request"


class DroneMode(enum.IntEnum):
    """Who is flying a drone, as reported in ``DroneStates.mode``."""

    FLOWN = 0  # flown by its agent's motor commands
    HOVER_HOLD = 1  # the world holds it in hover (agent silent, lost or late)
    WAITING = 2  # spawned, waiting for its agent's "ready"


class HoldReason(enum.StrEnum):
    """Why the world holds a drone in hover (also the fault and event kind it reports)."""

    AGENT_LOST = "agent_lost"  # its liveliness token vanished
    AGENT_SILENT = "agent_silent"  # no command for the hang timeout
    AGENT_LATE = "agent_late"  # realtime: too few commands in time to be flown
    GROUND_GUARD = "ground_guard"  # flown towards the ground: the world's firmware caught it


class EventKind(enum.StrEnum):
    """`event` messages' kinds (receivers accept any short name; these are the ones the system sends)."""

    JOIN = "join"
    REJOIN = "rejoin"
    READY = "ready"
    LEAVE = "leave"
    COLLISION = "collision"
    AGENT_LOST = "agent_lost"
    AGENT_SILENT = "agent_silent"
    AGENT_LATE = "agent_late"
    GROUND_GUARD = "ground_guard"
    WATCHDOG = "watchdog"  # an attitude loop ran out of setpoints: levelled and held along its plan
    RESUME = "resume"
    SPEED = "speed"  # the realtime clock changed speed, or the machine cannot keep up at the one set (world.pace)
    RESTART = "restart"
    FAULT_INJECTED = "fault_injected"
    WORLD_STARTED = "world_started"
    WORLD_STOPPED = "world_stopped"


class FaultKind(enum.StrEnum):
    """A scenario's `[[faults]] kind`."""

    KILL = "kill"  # SIGKILL to the agent
    STOP = "stop"  # SIGSTOP
    RESUME = "resume"  # SIGCONT
    DROP = "drop"  # lose a fraction of a link's messages (and delay the rest)
    DELAY = "delay"  # delay a link's messages


SIGNAL_FAULTS = (FaultKind.KILL, FaultKind.STOP, FaultKind.RESUME)


class Heights(enum.StrEnum):
    """`swarm study montecarlo --heights`: at which heights a study's transitions put their starts and goals."""

    SAME = "same"  # every start and goal of a run at one height (drawn per run)
    MIXED = "mixed"  # each start and goal at its own height
    ALTERNATE = "alternate"  # even runs same, odd runs mixed: the study as it was before --heights

    def same_height(self, run: int) -> bool:
        """Whether run `run` puts every start and goal at one height."""
        return self is Heights.SAME or (self is Heights.ALTERNATE and run % 2 == 0)


class Viewer(enum.StrEnum):
    """Where `swarm up --viewer` streams the run."""

    NATIVE = "native"  # the rerun viewer app
    WEB = "web"  # rerun's web viewer, served on this host


class Layout(enum.StrEnum):
    """Where `swarm up` without a scenario puts its N drones and where each flies (`swarm up --layout`)."""

    CIRCLE = "circle"  # a horizontal circle, each to the antipodal point: the head-on default
    SPHERE = "sphere"  # a sphere, each through the centre to its antipode
    GRID_SWAP = "grid-swap"  # two facing vertical grids, each drone to its mirror image in the other


class AgentSignal(enum.StrEnum):
    """What `swarm kill --signal` sends an agent (the names of the POSIX signals, without SIG)."""

    TERM = "TERM"  # leave in order
    KILL = "KILL"
    STOP = "STOP"
    CONT = "CONT"


class FaultLink(enum.StrEnum):
    """The links the world can make lossy (`[[faults]] key`)."""

    STATES = "states"  # what the agent hears
    COMMANDS = "commands"
    PLANS = "plans"  # its relayed prediction


class Role(enum.StrEnum):
    """The processes of a run, as the bus and the run directory name them (keys, logins, logs)."""

    WORLD = "world"
    AGENT = "agent"
    PLANNER = "planner"
    RECORDER = "recorder"
    SUPERVISOR = "supervisor"


class FallbackKind(enum.StrEnum):
    """What a drone flies when its MPC solve is not accepted (a plan's `fallback`; "" when it solved)."""

    SHIFTED = "shifted"  # the previous plan, one tick on
    HOLD = "hold"  # an LQR position hold where the drone is
    BRAKE = "brake"  # the previous plan would cross this tick's planes: an LQR hold where braking stops the drone


class ControlCommand(enum.StrEnum):
    """A `control` message's command (shutdown is the only one)."""

    SHUTDOWN = "shutdown"


class StopReason(enum.StrEnum):
    """Why a run stopped (the summary's `reason` when it succeeded, or the world's `stop_reason`)."""

    ALL_AT_GOAL = "every drone reached its goal"
    DURATION = "duration reached"
    SHUTDOWN = "shutdown requested"
    INTERRUPTED = "interrupted"
    SWARM_DOWN = "stopped by swarm down"
    WORLD_STOPPED = "the world stopped"
    WORLD_EXITED = "world exited"
    WORLD_LOST = "world lost"
    AGENT_START_FAILED = "agent failed to start"
    STARTUP_FAILED = "start-up failed"


class ExitCode(enum.IntEnum):
    """Exit statuses of `swarm` and of every process of a run."""

    OK = 0
    FAILURE = 1  # the run failed (reason printed)
    USAGE = 2  # a bad flag, value or file: nothing started (an agent refused at join too)
    WORLD_GONE = 3  # an agent whose world vanished
    INTERRUPTED = 130  # Ctrl-C before a run started
