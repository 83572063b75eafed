"""Bag tooling without rclpy: write, read, summarise and recover rosbag2 MCAP bags."""

from .errors import BagError
from .info import format_info
from .qos import Qos, make_qos, qos_from_yaml, qos_to_yaml
from .reader import BagMessage, BagReader, TopicInfo, check_mcap_file
from .recover import RecoverResult, recover
from .typestore import ensure_types, make_typestore, msgdef_and_hash
from .writer import BagWriter, mcap_file_name

__all__ = [
    "BagError", "BagMessage", "BagReader", "BagWriter", "Qos", "RecoverResult", "TopicInfo",
    "check_mcap_file", "ensure_types", "format_info", "make_qos", "make_typestore",
    "mcap_file_name", "msgdef_and_hash", "qos_from_yaml", "qos_to_yaml", "recover",
]
