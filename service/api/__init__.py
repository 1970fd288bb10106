"""HTTP and WebSocket surface: thin routes over service.domain."""
