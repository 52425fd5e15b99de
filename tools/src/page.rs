//! The HTML pages of `kestrel report` (`report.html`, `compare.html`, docs/architecture.md §11):
//! one file each, every image embedded as a data URI so that nothing is fetched, read top-down —
//! the outcome first, then the plots, then the tables — with what a reader seldom needs (the
//! configuration, where the roles ran) folded in `<details>`. Written with maud, whose templates
//! escape every text they insert, so no run's content can break the page.

use std::path::PathBuf;

use anyhow::Context;
use base64::Engine;
use maud::{html, Markup, DOCTYPE};

use crate::table::Table;

/// A plot of the page: its PNG and what it shows.
pub struct Figure {
    pub path: PathBuf,
    pub caption: String,
}

/// A section folded under its summary line.
pub struct Folded {
    pub summary: String,
    pub body: Markup,
}

/// One page, in reading order.
pub struct Page<'a> {
    pub title: String,
    /// How the run ended and whether its records agree: the first thing on the page.
    pub outcome: Markup,
    pub figures: &'a [Figure],
    pub tables: &'a [Table],
    pub folded: Vec<Folded>,
}

const STYLE: &str = "\
body { font-family: sans-serif; margin: 2em; max-width: 1300px; }
table { border-collapse: collapse; margin: 1em 0; }
caption { font-weight: bold; text-align: left; padding: 0.3em 0; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.6em; }
td { text-align: right; font-family: monospace; }
thead th { background: #eee; }
tbody th { text-align: left; font-weight: normal; font-family: monospace; }
.note { color: #555; font-size: 0.9em; }
.outcome { font-size: 1.3em; margin: 0.4em 0; }
.good { color: #11692b; }
.bad { color: #b00020; }
.warn { color: #8a5a00; }
.facts { display: flex; flex-wrap: wrap; gap: 0 2em; align-items: flex-start; }
figure { margin: 1em 0; }
img { max-width: 100%; border: 1px solid #ddd; }
details { margin: 0.6em 0; }
summary { cursor: pointer; font-weight: bold; }
pre { background: #f6f6f6; padding: 1em; overflow-x: auto; }
";

/// Render the page; fails only when a plot cannot be read.
pub fn render(page: &Page) -> anyhow::Result<String> {
    let mut images = Vec::with_capacity(page.figures.len());
    for figure in page.figures {
        let bytes = std::fs::read(&figure.path).with_context(|| format!("cannot read the plot {}", figure.path.display()))?;
        images.push(format!("data:image/png;base64,{}", base64::engine::general_purpose::STANDARD.encode(bytes)));
    }
    let markup = html! {
        (DOCTYPE)
        html lang="en" {
            head {
                meta charset="utf-8";
                title { (page.title) }
                style { (STYLE) }
            }
            body {
                h1 { (page.title) }
                section id="outcome" { (page.outcome) }
                @if !page.figures.is_empty() {
                    section id="plots" {
                        h2 { "Plots" }
                        @for (figure, source) in page.figures.iter().zip(&images) {
                            figure {
                                img alt=(figure.caption) src=(source);
                                figcaption { (figure.caption) }
                            }
                        }
                    }
                }
                @if !page.tables.is_empty() {
                    section id="tables" {
                        h2 { "Tables" }
                        @for table in page.tables { (table.to_html()) }
                    }
                }
                @for folded in &page.folded {
                    details {
                        summary { (folded.summary) }
                        (folded.body)
                    }
                }
            }
        }
    };
    Ok(markup.into_string() + "\n")
}

/// Text kept as written (a configuration file), escaped.
pub fn preformatted(text: &str) -> Markup {
    html! { pre { (text) } }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_text_is_escaped_and_the_outcome_comes_before_the_tables() {
        let mut table = Table::new("a <b> & \"c\"", &["x"]);
        table.row(vec!["<script>".into(), "1".into()]);
        let tables = [table];
        let page = Page {
            title: "run <1>".into(),
            outcome: html! { p { "completed & whole" } },
            figures: &[],
            tables: &tables,
            folded: vec![Folded { summary: "config".into(), body: preformatted("key = \"<v>\"") }],
        };
        let html = render(&page).expect("renders");
        assert!(html.contains("<title>run &lt;1&gt;</title>"));
        assert!(html.contains("<caption>a &lt;b&gt; &amp; &quot;c&quot;</caption>"));
        assert!(html.contains("<tr><th>&lt;script&gt;</th><td>1</td></tr>"));
        assert!(!html.contains("<script>"));
        assert!(html.contains("<details><summary>config</summary><pre>key = &quot;&lt;v&gt;&quot;</pre></details>"));
        assert!(html.find("completed &amp; whole") < html.find("<caption>"), "the outcome first");
    }
}
