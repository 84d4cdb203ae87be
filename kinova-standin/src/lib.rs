//! The stand-in library (issue 18, part 3): being built.
