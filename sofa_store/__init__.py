"""The SOFA store: visual dictionary, word observations, rank aggregation, intervals, SQLite persistence."""

from sofa_store.config import StoreConfig
from sofa_store.features import Features
from sofa_store.store import Store
from sofa_store.view import StoreView

__all__ = ["Features", "Store", "StoreConfig", "StoreView"]
