//! The plain-SVG helpers shared by the services' plots (the learner's learning curve, the
//! recorder's `against` comparison plot), which write their SVG by hand, without a plotting
//! dependency.

/// Escapes `s` for XML text and attribute values: `&`, `<`, `>` and `"`.
pub fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_the_xml_specials() {
        assert_eq!(xml_escape(r#"a<b & "c">"#), "a&lt;b &amp; &quot;c&quot;&gt;");
        assert_eq!(xml_escape("&lt;"), "&amp;lt;", "an ampersand is escaped once, before the others");
        assert_eq!(xml_escape("run 'x' 1"), "run 'x' 1", "everything else is left as it is");
        assert_eq!(xml_escape(""), "");
    }
}
