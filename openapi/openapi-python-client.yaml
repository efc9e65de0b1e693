# Configuration of openapi-python-client for openapi.json
# (`openapi-python-client generate --path openapi/openapi.json --config openapi/openapi-python-client.yaml`).
# The generator reads binary bodies only as application/octet-stream: the service's binary
# media types are binary bodies of their own Content-Type.
content_type_overrides:
  application/x-npy: application/octet-stream
  application/x-ply: application/octet-stream
  application/x-pcd: application/octet-stream
  image/png: application/octet-stream
