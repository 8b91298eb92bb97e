"""The emulated DAQ server: sim_rig in real time behind NI's NiDAQmx gRPC service.

``coopbeam-rt emulator serve`` (coopbeam_rt/cli/emulator.py) runs :class:`EmulatorServer`; the
``ni`` backend reaches it with ``daq="grpc://127.0.0.1:PORT"`` through the unmodified
``nidaqmx`` package. docs/hal-ni.md describes the RPCs, the control channel and the numbers.
"""

from sim_rig.daq.grpc.control import ControlService
from sim_rig.daq.grpc.process import EmulatorProcess, HeldPose, Plant, RigPlant
from sim_rig.daq.grpc.server import PLANTS, EmulatorServer, held_pose, make_emulator
from sim_rig.daq.grpc.servicer import IMPLEMENTED, DaqServicer

__all__ = [
    "IMPLEMENTED",
    
    "ControlService",
    "DaqServicer",
    "EmulatorProcess",
    "EmulatorServer",
    "HeldPose",
    "Plant",
    "PLANTS",
    "RigPlant",
    "held_pose",
    "make_emulator",
]
