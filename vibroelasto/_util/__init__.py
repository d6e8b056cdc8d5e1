"""Small helpers every layer may use (validation, atomic writes, TOML, progress bars).

Private: below every other package, importing none of them (only ``vibroelasto.errors``).
"""
