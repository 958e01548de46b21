"""quadhybrid: batch Monte-Carlo robustness analysis of hybrid quadrotor take-off and landing.

The model, maneuvers and controllers are those of "Robust take-off and landing for a quadrotor
vehicle" (equation numbers in the code refer to it). Everything exported here is pure and
`jit`/`vmap`-able unless it says otherwise; float64 needs `jax_enable_x64`.
"""

from . import program_cache as program_cache  # first: it digests the sources before they load
from .config import ConfigError as ConfigError
from .config import SweepConfig as SweepConfig
from .config import load_config as load_config
from .config import parse_config as parse_config
from .control import FFGains as FFGains
from .control import Landing as Landing
from .control import LandingDesign as LandingDesign
from .control import Takeoff as Takeoff
from .control import TakeoffDesign as TakeoffDesign
from .control import TLGains as TLGains
from .control import landing_robustness as landing_robustness
from .control import takeoff_robustness as takeoff_robustness
from .control import tracking_errors as tracking_errors
from .integrate import STATUS_NAMES as STATUS_NAMES
from .integrate import SimConfig as SimConfig
from .integrate import Status as Status
from .integrate import Trajectory as Trajectory
from .integrate import Transitions as Transitions
from .integrate import simulate as simulate
from .integrate import simulate_batch as simulate_batch
from .claims import PROPERTIES as PROPERTIES
from .claims import run_claim as run_claim
from .model import FF as FF
from .model import LL as LL
from .model import MODE_NAMES as MODE_NAMES
from .model import TL as TL
from .model import flow as flow
from .model import force_z as force_z
from .model import guard as guard
from .model import reset as reset
from .model import to_com as to_com
from .model import torque_contact as torque_contact
from .params import Environment as Environment
from .params import Nominal as Nominal
from .params import Params as Params
from .params import Vehicle as Vehicle
from .params import paper_params as paper_params
from .params import validate_params as validate_params
from .runner import run_sweep as run_sweep
from .signals import ConstantInput as ConstantInput
from .signals import Controller as Controller
from .signals import Measurement as Measurement
from .signals import NoisySensor as NoisySensor
from .signals import PerfectSensor as PerfectSensor
from .signals import constant_input as constant_input

__version__ = "0.1.0"
