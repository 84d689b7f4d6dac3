"""The safe real-time teleop loop (limits, deadman, e-stop, watchdog) and its state.

Typical use in the app::

    loop = TeleopLoop(spacemouse=SpaceMouse())   # real hidapi; omit for UI-only input
    loop.start()                                 # background thread at 100 Hz
    loop.set_ui_enable(True); loop.set_jog((0.5, 0, 0))
    state = loop.state()                         # or loop.subscribe(callback)
    loop.stop()
"""

from app.teleop.config import TCP_SPEED_CEILING as TCP_SPEED_CEILING
from app.teleop.config import TeleopConfig as TeleopConfig
from app.teleop.loop import ManualClock as ManualClock
from app.teleop.loop import TeleopLoop as TeleopLoop
from app.teleop.replay import replay_session as replay_session
from app.teleop.settings import TeleopSettings as TeleopSettings
from app.teleop.settings import teleop_settings as teleop_settings
from app.teleop.state import TeleopState as TeleopState
