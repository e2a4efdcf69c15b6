//! What each command does, between the CLI's arguments and the library.
