//! Values a user picks by name (planners, samplers, dataset kinds, kernel paths): one table of
//! (name, value) pairs per type, which the CLI's parsers, settings from the environment and
//! error messages all read.

pub trait Named: Copy + PartialEq + 'static {
    /// Every value with its name as the user types it.
    const NAMES: &'static [(&'static str, Self)];

    /// The value named `name`.
    fn parse(name: &str) -> Option<Self> {
        Self::NAMES.iter().find(|(n, _)| *n == name).map(|(_, v)| *v)
    }

    /// This value's name.
    fn name(self) -> &'static str {
        Self::NAMES.iter().find(|(_, v)| *v == self).map(|(n, _)| *n).expect("every value is named")
    }

    /// Every name, for messages: "a, b, c".
    fn names() -> String {
        Self::NAMES.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ")
    }
}

/// `name` parsed as a `T`, or a message listing the names `T` takes.
pub fn parse<T: Named>(name: &str) -> Result<T, String> {
    T::parse(name).ok_or_else(|| format!("{name:?} is not one of {}", T::names()))
}
