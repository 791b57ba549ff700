#!/usr/bin/env bash
# Regenerate hardware/delta_array_pb2.py from hardware/delta_array.proto with the protoc
# bundled in grpcio-tools (pip install grpcio-tools). Run from anywhere:
#     bash hardware/regen_proto.sh
# The generated module must import with the installed protobuf runtime: protobuf checks
# that the runtime is not older than the gencode (tests/hardware/test_protocol.py
# imports it). Commit the regenerated file together with the .proto.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$here"
python -m grpc_tools.protoc --version
python -m grpc_tools.protoc -I. --python_out=. delta_array.proto
# Generated code is not ours to lint.
sed -i '1i # ruff: noqa' delta_array_pb2.py
python -c "import sys; sys.path.insert(0, '.'); import delta_array_pb2; print('ok:', delta_array_pb2.DESCRIPTOR.name)"
