"""The world as data: geometry, primitive bodies, object kinds, scenes and the robot spec.

Nothing here simulates or plans; every other package reads these types. Robots live as data in
``momagen/robots/<name>/`` and scene layouts in ``momagen/scenes/``.
"""
