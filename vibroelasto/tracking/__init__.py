"""Windowed normalized cross-correlation along A-lines: displacement, quality and strain."""
