//! Markup with escaping by default: the report's HTML and SVG are built only through [`crate::html!`],
//! whose format string is a literal of this crate (trusted markup) and every one of whose
//! arguments is escaped ([`Esc`]) as it is written. Markup made elsewhere (a chart) goes in as
//! an [`Html`] value, which only this module's macro can make. Nothing from a record, a name
//! or a message can become a tag or an attribute.

use std::fmt::{self, Display, Write};

/// Markup built by [`crate::html!`] (so every piece of text in it was escaped).
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Html(String);

impl Html {
    pub fn new() -> Html {
        Html(String::new())
    }
    /// Appends markup made by [`crate::html!`].
    pub fn push(&mut self, other: &Html) {
        self.0.push_str(&other.0);
    }
    /// Appends a literal of this crate's code (markup with nothing interpolated).
    pub fn lit(&mut self, s: &'static str) {
        self.0.push_str(s);
    }
    pub fn into_string(self) -> String {
        self.0
    }
    pub fn as_str(&self) -> &str {
        &self.0
    }
    #[doc(hidden)]
    pub fn raw_mut(&mut self) -> &mut String {
        &mut self.0
    }
}

/// A value written escaped for HTML text and double- or single-quoted attributes.
pub struct Esc<T>(pub T);

impl<T: Display> Display for Esc<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        struct W<'a, 'b>(&'a mut fmt::Formatter<'b>);
        impl Write for W<'_, '_> {
            fn write_str(&mut self, s: &str) -> fmt::Result {
                for c in s.chars() {
                    match c {
                        '&' => self.0.write_str("&amp;")?,
                        '<' => self.0.write_str("&lt;")?,
                        '>' => self.0.write_str("&gt;")?,
                        '"' => self.0.write_str("&quot;")?,
                        '\'' => self.0.write_str("&#39;")?,
                        c => self.0.write_char(c)?,
                    }
                }
                Ok(())
            }
        }
        // Precision and width (`{:.1}`) apply to the value, then the result is escaped.
        match (f.precision(), f.width()) {
            (Some(p), _) => write!(W(f), "{:.*}", p, self.0),
            _ => write!(W(f), "{}", self.0),
        }
    }
}

/// Escapes text (for tests and for callers that need a plain string).
pub fn esc(s: &str) -> String {
    Esc(s).to_string()
}

/// `html!(out, "<td>{}</td>", value, ...)`: appends to `out` (an [`Html`]) the literal format
/// string with every argument escaped. Arguments are positional only: a `{name}` captured from
/// the scope would not be escaped, so the format strings of this crate use none (the report's
/// markup test would find one).
#[macro_export]
macro_rules! html {
    ($out:expr, $fmt:literal $(, $arg:expr)* $(,)?) => {{
        use ::std::fmt::Write as _;
        let _ = write!($out.raw_mut(), $fmt $(, $crate::report::html::Esc(&$arg))*);
    }};
}

impl Display for Html {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_argument_is_escaped_and_numbers_keep_their_format() {
        let mut h = Html::new();
        crate::html!(
            h,
            "<b title=\"{}\">{}</b> {:.1}",
            "\"'><img src=x>",
            "<script>",
            2.345f64
        );
        assert_eq!(
            h.as_str(),
            "<b title=\"&quot;&#39;&gt;&lt;img src=x&gt;\">&lt;script&gt;</b> 2.3"
        );
        assert_eq!(esc("<a & \"b\">"), "&lt;a &amp; &quot;b&quot;&gt;");
    }
}
