"""The scenario's faults, where the plant emulator's modules have always imported them.

They are defined in :mod:`hil.faults` (below both nodes, so the controller can load a
scenario without the plant); this module only re-exports them.
"""

from __future__ import annotations

from hil.faults import CHANNEL_SENSORS as CHANNEL_SENSORS
from hil.faults import FAULT_TYPES as FAULT_TYPES
from hil.faults import LOAD_TYPES as LOAD_TYPES
from hil.faults import RUDDER_SENSORS as RUDDER_SENSORS
from hil.faults import SENSOR_NAMES as SENSOR_NAMES
from hil.faults import ChannelFault as ChannelFault
from hil.faults import ConstantLoad as ConstantLoad
from hil.faults import Fault as Fault
from hil.faults import FaultError as FaultError
from hil.faults import FaultSet as FaultSet
from hil.faults import HardOver as HardOver
from hil.faults import LoadProfile as LoadProfile
from hil.faults import LoadTorque as LoadTorque
from hil.faults import OscillatoryFailure as OscillatoryFailure
from hil.faults import PlantFaultInputs as PlantFaultInputs
from hil.faults import SensorBias as SensorBias
from hil.faults import SensorDrift as SensorDrift
from hil.faults import SensorEffect as SensorEffect
from hil.faults import SensorFault as SensorFault
from hil.faults import SensorGain as SensorGain
from hil.faults import SensorNoise as SensorNoise
from hil.faults import SensorSpike as SensorSpike
from hil.faults import SensorStuck as SensorStuck
from hil.faults import SilentChannel as SilentChannel
from hil.faults import SineLoad as SineLoad
from hil.faults import SpuriousDamping as SpuriousDamping
from hil.faults import SupplyPressureLoss as SupplyPressureLoss
from hil.faults import TableLoad as TableLoad
from hil.faults import TimedFault as TimedFault
from hil.faults import ValveJam as ValveJam
from hil.faults import ValveNullBias as ValveNullBias
