"""The rwbike interface contract: topic names, QoS, frames, message conversions, and MCAP bag record/play/read."""
