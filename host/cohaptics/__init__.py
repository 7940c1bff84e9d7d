"""CoHaptics host SDK: device client, controller, mocap, renderer and simulator."""

__version__ = "0.1.0"
