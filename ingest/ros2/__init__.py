"""ROS 2 bags: the message types and ``dpp export ros2`` (export), one bag -> dataset
rows (extract, the per-file task of ``dpp ingest --map``), the topic map."""
