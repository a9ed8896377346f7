"""Generated protobuf / gRPC code for iec_motion.v1 (see regen.py; do not edit by hand).

from iec_motion.proto import iec_motion_pb2 as pb, iec_motion_pb2_grpc as rpc
"""
