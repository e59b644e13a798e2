"""Helpers every part uses: files written atomically and outputs checked first (io), progress
bars, benchmark timing, and the description of the machine a number was measured on."""

__all__: list[str] = []
