"""rwbike's MCAP bags: write, read, recover, record, play and analyse them (docs/bags.md)."""
