"""System of record: SQLAlchemy metadata in a database, bulk data as content-addressed blobs."""
