//! The report as a list of blocks, rendered twice: a self-contained HTML page (figures
//! as inline SVG, no external resource) and its Markdown twin (figures as files beside it).

/// One block of the report.
#[derive(Debug, Clone)]
pub enum Block {
    /// A heading of level 1–4.
    Heading(u8, String),
    /// A paragraph of plain text.
    Text(String),
    /// A paragraph set apart in bold (a partial folder's `220 of 320 runs`).
    Banner(String),
    /// A table, with the DuckDB query that reproduces it.
    Table(Table),
    /// A figure (SVG).
    Figure(Figure),
}

/// A table of text cells.
#[derive(Debug, Clone, Default)]
pub struct Table {
    /// Column headers.
    pub header: Vec<String>,
    /// Rows of cells.
    pub rows: Vec<Vec<String>>,
    /// The DuckDB query that gives its numbers from the Parquet.
    pub query: Option<String>,
    /// Folded away in the HTML page (a long table).
    pub folded: bool,
}

/// A figure.
#[derive(Debug, Clone)]
pub struct Figure {
    /// File stem of the Markdown twin's copy (`figures/<name>.svg`), unique in the report.
    pub name: String,
    /// What it shows.
    pub caption: String,
    /// The SVG document.
    pub svg: String,
}

fn escape(s: &str) -> String {
    escape_text(s).replace('"', "&quot;")
}

/// Text with `code` spans as HTML.
fn inline_html(s: &str) -> String {
    escape(s)
        .split('`')
        .enumerate()
        .map(|(i, part)| if i % 2 == 1 { format!("<code>{part}</code>") } else { part.to_string() })
        .collect()
}

const STYLE: &str = "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}\
table{border-collapse:collapse;margin:0.5em 0;font-size:0.9em}th,td{border:1px solid #bbb;padding:0.2em 0.5em;\
text-align:right}th{background:#eee}td:first-child,th:first-child{text-align:left}pre{background:#f6f6f6;\
padding:0.6em;overflow-x:auto;font-size:0.85em}figure{margin:1em 0}figcaption{font-size:0.9em;color:#444}\
svg{max-width:100%;height:auto}details{margin:0.3em 0}.banner{background:#fff3cd;border:1px solid #e0c060;\
padding:0.5em 0.8em}";

/// The HTML page.
pub fn to_html(title: &str, blocks: &[Block]) -> String {
    let mut h = format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n",
        escape(title)
    );
    for b in blocks {
        match b {
            Block::Heading(level, text) => h.push_str(&format!("<h{level}>{}</h{level}>\n", inline_html(text))),
            Block::Text(text) => h.push_str(&format!("<p>{}</p>\n", inline_html(text))),
            Block::Banner(text) => {
                h.push_str(&format!("<p class=\"banner\"><strong>{}</strong></p>\n", inline_html(text)))
            }
            Block::Table(t) => {
                let mut table = String::from("<table>\n<tr>");
                for c in &t.header {
                    table.push_str(&format!("<th>{}</th>", inline_html(c)));
                }
                table.push_str("</tr>\n");
                for r in &t.rows {
                    table.push_str("<tr>");
                    for c in r {
                        table.push_str(&format!("<td>{}</td>", inline_html(c)));
                    }
                    table.push_str("</tr>\n");
                }
                table.push_str("</table>\n");
                if t.folded {
                    h.push_str(&format!("<details><summary>{} rows</summary>\n{table}</details>\n", t.rows.len()));
                } else {
                    h.push_str(&table);
                }
                if let Some(q) = &t.query {
                    h.push_str(&format!(
                        "<details><summary>DuckDB query of this table</summary>\n<pre><code>{}</code></pre>\n</details>\n",
                        escape(q)
                    ));
                }
            }
            Block::Figure(f) => h.push_str(&format!(
                "<figure>\n{}\n<figcaption>{}</figcaption>\n</figure>\n",
                strip_xml_declaration(&f.svg),
                inline_html(&f.caption)
            )),
        }
    }
    h.push_str("</body>\n</html>\n");
    h
}

fn strip_xml_declaration(svg: &str) -> &str {
    match svg.find("<svg") {
        Some(i) => &svg[i..],
        None => svg,
    }
}

/// Text as Markdown that shows it as written: `<`, `>` and `&` outside the `code` spans
/// as HTML entities (a name or reason holding HTML stays text).
fn inline_md(s: &str) -> String {
    let parts: Vec<String> = s
        .split('`')
        .enumerate()
        .map(|(i, part)| if i % 2 == 1 { part.to_string() } else { escape_text(part) })
        .collect();
    parts.join("`")
}

/// `&`, `<`, `>` as HTML entities.
fn escape_text(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

fn cell_md(s: &str) -> String {
    inline_md(s).replace('|', "\\|")
}

/// The Markdown twin; figure `f` is referenced as `figures/<f.name>.svg`.
pub fn to_markdown(blocks: &[Block]) -> String {
    let mut m = String::new();
    for b in blocks {
        match b {
            Block::Heading(level, text) => {
                m.push_str(&format!("{} {}\n\n", "#".repeat(usize::from(*level)), inline_md(text)));
            }
            Block::Text(text) => m.push_str(&format!("{}\n\n", inline_md(text))),
            Block::Banner(text) => m.push_str(&format!("> **{}**\n\n", inline_md(text))),
            Block::Table(t) => {
                let head: Vec<String> = t.header.iter().map(|c| cell_md(c)).collect();
                m.push_str(&format!("| {} |\n|{}\n", head.join(" | "), "---|".repeat(t.header.len())));
                for r in &t.rows {
                    let cells: Vec<String> = r.iter().map(|c| cell_md(c)).collect();
                    m.push_str(&format!("| {} |\n", cells.join(" | ")));
                }
                m.push('\n');
                if let Some(q) = &t.query {
                    m.push_str(&format!(
                        "<details><summary>DuckDB query of this table</summary>\n\n```sql\n{q}\n```\n\n</details>\n\n"
                    ));
                }
            }
            Block::Figure(f) => {
                m.push_str(&format!("![{}](figures/{}.svg)\n\n*{}*\n\n", f.name, f.name, inline_md(&f.caption)));
            }
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn user_text_stays_text_in_the_markdown() {
        let table =
            Table { header: vec!["a".into()], rows: vec![vec!["<script>x</script>|".into()]], ..Table::default() };
        let blocks = [
            Block::Heading(1, "Study `<b>x</b>` <img src=x onerror=alert(1)> & co".into()),
            Block::Text("a <i>reason</i>".into()),
            Block::Table(table),
        ];
        let md = to_markdown(&blocks);
        for raw in ["<img", "<i>", "<script>"] {
            assert!(!md.contains(raw), "{raw} in {md}");
        }
        // code spans show their text as written (Markdown does not decode entities there)
        assert!(md.contains("# Study `<b>x</b>` &lt;img src=x onerror=alert(1)&gt; &amp; co"), "{md}");
        assert!(
            md.contains("a &lt;i&gt;reason&lt;/i&gt;") && md.contains("| &lt;script&gt;x&lt;/script&gt;\\| |"),
            "{md}"
        );
    }
}
