"""The MuJoCo MorphoGear: MJCF from params, servo and error models, terrain, mocap, the
Vehicle implementation and the lockstep runner."""

from .lockstep import ControlOutput, FallCriteria, LockstepRunner, RunLog, ScriptedController
from .mocap import MocapPose, MocapSource
from .servo import ErrorModel, JointErrors
from .terrain import Terrain
from .world import MujocoVehicle, SimulationDiverged, StartPose, VehicleInputError

__all__ = ["ControlOutput", "ErrorModel", "FallCriteria", "JointErrors", "LockstepRunner",
           "MocapPose", "MocapSource", "MujocoVehicle", "RunLog", "ScriptedController",
           "SimulationDiverged", "StartPose", "Terrain", "VehicleInputError"]
