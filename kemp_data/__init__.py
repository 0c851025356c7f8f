"""kemp_data: dataset adapters, the Scene type, vectorization and agent-centric shards."""

__version__ = "0.2.0"
