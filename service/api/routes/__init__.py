"""One router per resource; ``service.main`` mounts them under ``/v1``."""
