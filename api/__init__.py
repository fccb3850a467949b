"""HTTP interface: FastAPI application, routes and the ``lom`` command line."""
