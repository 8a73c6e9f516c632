"""The rosbag2 format ``record`` and ``reindex`` write (no rclpy, so offline tools stay light)."""

from rosbags.rosbag2 import StoragePlugin

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
BAG_VERSION = 9  # the metadata version Jazzy's rosbag2 writes (BagMetadata::version)
