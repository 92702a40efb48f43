"""The autopilots the emulator imitates, one module each: :mod:`.px4` (default) and :mod:`.ardupilot`,
both on the :class:`~.base.Personality` interface; their commanders (the pure arming / mode /
land-detector state machines) in :mod:`.px4_commander` and :mod:`.ardupilot_commander`, their shared
wire values in :mod:`.common`; :mod:`.registry` picks one by name. (Nothing is imported here: the
onboard autopilot imports :mod:`.common`, and the personalities import the autopilot.)"""
