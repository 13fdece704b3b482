"""Vehicle drivers behind one async interface (:class:`agents.drivers.base.Driver`)."""
