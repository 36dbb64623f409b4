"""Export formats the API streams: KITTI label_02 text, ASAM OpenLABEL 1.0 JSON, Foxglove MCAP."""
