"""Persistence: SQLAlchemy 2 ORM, migrations and the services that own the rules needing I/O."""
