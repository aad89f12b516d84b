"""supervisors package of columna-gym."""

__all__: list[str] = []
