"""The store: immutable Parquet files (written atomically) queried with DuckDB; imports autolabel.

Layout and the commit protocol: storage.layout and storage.atomic. Entry points:
``open_store(root)`` -> Store; ``connect(store)`` -> in-memory DuckDB with views ``sequences``,
``frames``, ``tracks``, ``boxes``; ``read_frame``/``read_sequence`` (storage.frames);
``write_tracks``/``read_tracks`` (storage.tracks); ``list_datasets``/``list_sequences``/
``list_frames`` (storage.datasets); ``ingest_kitti``/``ingest_mcap`` (storage.ingest),
``ingest_av2`` (storage.ingest_av2).
"""
