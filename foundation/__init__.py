"""The shared ground floor: params schema and loaders, errors, protocol ids and constants,
control tables, frame and quaternion maths. Every other package may import it; it imports
nothing of the project's own."""
