"""The rwbike interface contract: topic names, QoS, frames, message conversions, and the node helpers (entry, parameters, shutdown, times, argument types)."""
