"""MAVLink conventions both ends use, written once: mode packing (:mod:`link.wire.modes`), parameter
value encoding (:mod:`link.wire.params`) and attitude frames (:mod:`link.wire.frames`). Pure: no I/O."""
