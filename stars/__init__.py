"""STARS core: scenario records, graph construction, the HDF5 store, batches, models, training.

``import stars`` stays light: it imports neither torch nor the simulator. Sub-modules are
imported on use (``from stars.graph import edge_features``).
"""

__version__ = "0.1.0"

from stars.errors import RecordError, UserError  # noqa: F401
from stars.record import DatasetInfo, Scenario  # noqa: F401
