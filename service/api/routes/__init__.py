"""One router per resource; ``tpvp_service.main`` mounts them under ``/v1``."""
