"""hmars_rl: hierarchical multi-agent RL for human-robot search teams (H-MARS)."""

import os

__version__ = "0.1.0"

# torch's CPU allocator backs large tensors with transparent huge pages when this is set (read
# once, at its first allocation): a fresh 150 MB observation batch then costs a few hundred page
# faults instead of ~37k, which took most of an observation's time (docs/BENCHMARKS.md). A
# value the user set is kept.
os.environ.setdefault("THP_MEM_ALLOC_ENABLE", "1")
