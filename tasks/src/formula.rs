//! The formulas of procedure files: arithmetic over `f64` with named values, written for this
//! project (it replaced `evalexpr`, whose releases from 12 on are AGPL-3.0-only, which a
//! `MIT OR Apache-2.0` workspace cannot ship).
//!
//! Grammar (loosest first): `a + b`, `a - b`; `a * b`, `a / b`, `a % b`; unary `-a`, `+a`;
//! `a ^ b` (right-associative, binds tighter than unary minus: `-2^2` is −4); numbers (`2`,
//! `0.5`, `1e-3`), names (`cap_radius`), parentheses and calls `f(a, …)` of [`FUNCTIONS`],
//! each also as `math::f`. Parsing checks every call's argument count and nests at most
//! [`MAX_DEPTH`] deep, so no text can overflow the stack. Evaluation fails on a name without a
//! value and on a result that is not finite; it never panics.

use std::collections::BTreeSet;

/// How deep parentheses, calls and unary signs may nest.
pub const MAX_DEPTH: usize = 64;
/// How many numbers, names and symbols a formula may have (so that a chain `1+1+…` cannot
/// make a tree deep enough to overflow the stack when evaluated or dropped).
pub const MAX_TOKENS: usize = 1000;

/// The functions a formula may call, with their argument counts (`None`: one or more).
pub const FUNCTIONS: [(&str, Option<usize>); 12] = [
    ("abs", Some(1)),
    ("min", None),
    ("max", None),
    ("floor", Some(1)),
    ("ceil", Some(1)),
    ("round", Some(1)),
    ("sqrt", Some(1)),
    ("sin", Some(1)),
    ("cos", Some(1)),
    ("tan", Some(1)),
    ("exp", Some(1)),
    ("ln", Some(1)),
];

/// Why a text is no formula: what, at which character (from 0).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("at character {at}: {why}")]
pub struct ParseError {
    pub at: usize,
    pub why: String,
}

/// Why a formula has no value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FormulaError {
    #[error("`{0}` has no value")]
    Unknown(String),
    #[error("it is not finite ({0})")]
    NotFinite(f64),
}

/// A parsed formula.
#[derive(Debug, Clone, PartialEq)]
pub struct Formula {
    root: Node,
}

#[derive(Debug, Clone, PartialEq)]
enum Node {
    Num(f64),
    Name(String),
    Neg(Box<Node>),
    Bin(Op, Box<Node>, Box<Node>),
    Call(usize, Vec<Node>),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Op {
    Add,
    Sub,
    Mul,
    Div,
    Rem,
    Pow,
}

#[derive(Debug, Clone, PartialEq)]
enum Token {
    Num(f64),
    Name(String),
    Sym(char),
}

fn lex(text: &str) -> Result<Vec<(usize, Token)>, ParseError> {
    let chars: Vec<(usize, char)> = text.char_indices().collect();
    let mut out = vec![];
    let mut i = 0;
    let at = |i: usize| chars.get(i).map_or(text.len(), |c| c.0);
    while let Some(&(pos, c)) = chars.get(i) {
        if c.is_whitespace() {
            i += 1;
        } else if c.is_ascii_digit() || c == '.' {
            let start = i;
            while chars
                .get(i)
                .is_some_and(|&(_, d)| d.is_ascii_digit() || d == '.')
            {
                i += 1;
            }
            // An exponent: `e` or `E`, a sign, digits.
            if chars.get(i).is_some_and(|&(_, d)| d == 'e' || d == 'E') {
                let mut j = i + 1;
                if chars.get(j).is_some_and(|&(_, d)| d == '+' || d == '-') {
                    j += 1;
                }
                if chars.get(j).is_some_and(|&(_, d)| d.is_ascii_digit()) {
                    i = j;
                    while chars.get(i).is_some_and(|&(_, d)| d.is_ascii_digit()) {
                        i += 1;
                    }
                }
            }
            let s = &text[pos..at(i)];
            let v: f64 = s.parse().map_err(|_| ParseError {
                at: at(start),
                why: format!("`{s}` is no number"),
            })?;
            out.push((pos, Token::Num(v)));
        } else if c.is_ascii_alphabetic() || c == '_' {
            let start = i;
            loop {
                while chars
                    .get(i)
                    .is_some_and(|&(_, d)| d.is_ascii_alphanumeric() || d == '_')
                {
                    i += 1;
                }
                // `math::abs`: a path of names.
                let colons = chars.get(i).is_some_and(|&(_, d)| d == ':')
                    && chars.get(i + 1).is_some_and(|&(_, d)| d == ':')
                    && chars
                        .get(i + 2)
                        .is_some_and(|&(_, d)| d.is_ascii_alphabetic() || d == '_');
                if !colons {
                    break;
                }
                i += 2;
            }
            out.push((pos, Token::Name(text[at(start)..at(i)].to_string())));
        } else if "+-*/%^(),".contains(c) {
            out.push((pos, Token::Sym(c)));
            i += 1;
        } else {
            return Err(ParseError {
                at: pos,
                why: format!("`{c}` is no part of a formula"),
            });
        }
    }
    Ok(out)
}

struct Parser {
    tokens: Vec<(usize, Token)>,
    next: usize,
    end: usize,
    depth: usize,
}

impl Parser {
    fn peek(&self) -> Option<&Token> {
        self.tokens.get(self.next).map(|t| &t.1)
    }
    fn at(&self) -> usize {
        self.tokens.get(self.next).map_or(self.end, |t| t.0)
    }
    fn fail<T>(&self, why: impl Into<String>) -> Result<T, ParseError> {
        Err(ParseError {
            at: self.at(),
            why: why.into(),
        })
    }
    fn eat(&mut self, c: char) -> bool {
        if self.peek() == Some(&Token::Sym(c)) {
            self.next += 1;
            true
        } else {
            false
        }
    }
    fn deeper(&mut self) -> Result<(), ParseError> {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            return self.fail(format!("nested deeper than {MAX_DEPTH}"));
        }
        Ok(())
    }

    /// `sum := product (("+" | "-") product)*`
    fn sum(&mut self) -> Result<Node, ParseError> {
        let mut left = self.product()?;
        loop {
            let op = if self.eat('+') {
                Op::Add
            } else if self.eat('-') {
                Op::Sub
            } else {
                return Ok(left);
            };
            left = Node::Bin(op, Box::new(left), Box::new(self.product()?));
        }
    }

    /// `product := unary (("*" | "/" | "%") unary)*`
    fn product(&mut self) -> Result<Node, ParseError> {
        let mut left = self.unary()?;
        loop {
            let op = if self.eat('*') {
                Op::Mul
            } else if self.eat('/') {
                Op::Div
            } else if self.eat('%') {
                Op::Rem
            } else {
                return Ok(left);
            };
            left = Node::Bin(op, Box::new(left), Box::new(self.unary()?));
        }
    }

    /// `unary := ("-" | "+") unary | power`
    fn unary(&mut self) -> Result<Node, ParseError> {
        if self.eat('-') {
            self.deeper()?;
            let n = Node::Neg(Box::new(self.unary()?));
            self.depth -= 1;
            Ok(n)
        } else if self.eat('+') {
            self.deeper()?;
            let n = self.unary()?;
            self.depth -= 1;
            Ok(n)
        } else {
            self.power()
        }
    }

    /// `power := atom ("^" unary)?` (right-associative: `2^3^2` is 2^9)
    fn power(&mut self) -> Result<Node, ParseError> {
        let base = self.atom()?;
        if self.eat('^') {
            self.deeper()?;
            let exp = self.unary()?;
            self.depth -= 1;
            Ok(Node::Bin(Op::Pow, Box::new(base), Box::new(exp)))
        } else {
            Ok(base)
        }
    }

    /// `atom := number | name | name "(" sum ("," sum)* ")" | "(" sum ")"`
    fn atom(&mut self) -> Result<Node, ParseError> {
        let start = self.at();
        match self.peek().cloned() {
            Some(Token::Num(v)) => {
                self.next += 1;
                Ok(Node::Num(v))
            }
            Some(Token::Name(name)) => {
                self.next += 1;
                if !self.eat('(') {
                    return Ok(Node::Name(name));
                }
                let short = name.strip_prefix("math::").unwrap_or(&name);
                let Some(f) = FUNCTIONS.iter().position(|(n, _)| *n == short) else {
                    let known: Vec<&str> = FUNCTIONS.iter().map(|f| f.0).collect();
                    return Err(ParseError {
                        at: start,
                        why: format!("no function `{name}` (there are {})", known.join(", ")),
                    });
                };
                self.deeper()?;
                let mut args = vec![];
                if !self.eat(')') {
                    loop {
                        args.push(self.sum()?);
                        if self.eat(')') {
                            break;
                        }
                        if !self.eat(',') {
                            return self.fail(format!("expected `,` or `)` in `{name}(…)`"));
                        }
                    }
                }
                self.depth -= 1;
                let ok = match FUNCTIONS[f].1 {
                    Some(n) => args.len() == n,
                    None => !args.is_empty(),
                };
                if !ok {
                    let want = FUNCTIONS[f]
                        .1
                        .map_or("one or more".to_string(), |n| n.to_string());
                    return Err(ParseError {
                        at: start,
                        why: format!("`{name}` takes {want} arguments, given {}", args.len()),
                    });
                }
                Ok(Node::Call(f, args))
            }
            Some(Token::Sym('(')) => {
                self.next += 1;
                self.deeper()?;
                let inner = self.sum()?;
                if !self.eat(')') {
                    return self.fail("expected `)`");
                }
                self.depth -= 1;
                Ok(inner)
            }
            Some(Token::Sym(c)) => {
                self.fail(format!("expected a number, a name or `(`, found `{c}`"))
            }
            None => self.fail("the formula ends where a number, a name or `(` should be"),
        }
    }
}

impl Formula {
    /// Parses `text`.
    pub fn parse(text: &str) -> Result<Formula, ParseError> {
        let tokens = lex(text)?;
        if tokens.len() > MAX_TOKENS {
            return Err(ParseError {
                at: tokens.get(MAX_TOKENS).map_or(0, |t| t.0),
                why: format!("longer than {MAX_TOKENS} numbers, names and symbols"),
            });
        }
        let mut p = Parser {
            tokens,
            next: 0,
            end: text.len(),
            depth: 0,
        };
        let root = p.sum()?;
        if let Some(t) = p.peek() {
            let what = match t {
                Token::Num(v) => v.to_string(),
                Token::Name(n) => n.clone(),
                Token::Sym(c) => c.to_string(),
            };
            return p.fail(format!("`{what}` follows a whole formula"));
        }
        Ok(Formula { root })
    }

    /// The names this formula reads (not the functions it calls).
    pub fn names(&self) -> BTreeSet<String> {
        let mut out = BTreeSet::new();
        let mut todo = vec![&self.root];
        while let Some(n) = todo.pop() {
            match n {
                Node::Num(_) => {}
                Node::Name(s) => {
                    out.insert(s.clone());
                }
                Node::Neg(a) => todo.push(a),
                Node::Bin(_, a, b) => {
                    todo.push(a);
                    todo.push(b);
                }
                Node::Call(_, args) => todo.extend(args),
            }
        }
        out
    }

    /// The value, with each name's from `value`; a result that is not finite is an error.
    pub fn eval(&self, value: &dyn Fn(&str) -> Option<f64>) -> Result<f64, FormulaError> {
        let x = eval(&self.root, value)?;
        if x.is_finite() {
            Ok(x)
        } else {
            Err(FormulaError::NotFinite(x))
        }
    }
}

fn eval(n: &Node, value: &dyn Fn(&str) -> Option<f64>) -> Result<f64, FormulaError> {
    Ok(match n {
        Node::Num(v) => *v,
        Node::Name(s) => value(s).ok_or_else(|| FormulaError::Unknown(s.clone()))?,
        Node::Neg(a) => -eval(a, value)?,
        Node::Bin(op, a, b) => {
            let (a, b) = (eval(a, value)?, eval(b, value)?);
            match op {
                Op::Add => a + b,
                Op::Sub => a - b,
                Op::Mul => a * b,
                Op::Div => a / b,
                Op::Rem => a % b,
                Op::Pow => a.powf(b),
            }
        }
        Node::Call(f, args) => {
            let mut xs = Vec::with_capacity(args.len());
            for a in args {
                xs.push(eval(a, value)?);
            }
            let x = xs.first().copied().unwrap_or(f64::NAN);
            match FUNCTIONS.get(*f).map_or("", |f| f.0) {
                "abs" => x.abs(),
                "min" => xs.iter().copied().fold(f64::INFINITY, f64::min),
                "max" => xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                "floor" => x.floor(),
                "ceil" => x.ceil(),
                "round" => x.round(),
                "sqrt" => x.sqrt(),
                "sin" => x.sin(),
                "cos" => x.cos(),
                "tan" => x.tan(),
                "exp" => x.exp(),
                "ln" => x.ln(),
                _ => f64::NAN,
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(text: &str) -> f64 {
        let names = |n: &str| match n {
            "a" => Some(2.0),
            "cap_radius" => Some(16.5),
            "pi" => Some(std::f64::consts::PI),
            _ => None,
        };
        Formula::parse(text).unwrap().eval(&names).unwrap()
    }

    #[test]
    fn arithmetic_follows_the_usual_precedence() {
        assert_eq!(v("1 + 2 * 3"), 7.0);
        assert_eq!(v("(1 + 2) * 3"), 9.0);
        assert_eq!(v("7 / 2"), 3.5);
        assert_eq!(v("7 % 4"), 3.0);
        assert_eq!(v("2 ^ 3 ^ 2"), 512.0);
        assert_eq!(v("-2 ^ 2"), -4.0);
        assert_eq!(v("2 ^ -1"), 0.5);
        assert_eq!(v("--a"), 2.0);
        assert_eq!(v("1 - 2 - 3"), -4.0);
        assert_eq!(v("1.5e1 + .5"), 15.5);
        assert_eq!(v("2e-3 * 1000"), 2.0);
    }

    #[test]
    fn the_shipped_procedures_formulas_give_what_evalexpr_gave() {
        let revs = 1.2;
        let want = f64::max(
            (f64::max(revs * 2.0 * std::f64::consts::PI * 16.5 / 30.0, 2.0 * revs)).ceil(),
            1.0,
        );
        let names = |n: &str| match n {
            "revs" => Some(-revs),
            "cap_radius" => Some(16.5),
            "span_mm" => Some(30.0),
            "pi" => Some(std::f64::consts::PI),
            _ => None,
        };
        let f = Formula::parse(
            "max(ceil(max(math::abs(revs) * 2 * pi * cap_radius / span_mm, 2 * math::abs(revs))), 1)",
        )
        .unwrap();
        assert_eq!(f.eval(&names).unwrap(), want);
        assert_eq!(
            f.names().into_iter().collect::<Vec<_>>(),
            ["cap_radius", "pi", "revs", "span_mm"]
        );
        assert_eq!(v("cap_radius + a"), 18.5);
        assert_eq!(v("min(3, a, 5)"), 2.0);
    }

    #[test]
    fn bad_text_is_refused_with_where() {
        for (text, at, says) in [
            ("a +* 2", 3, "found `*`"),
            ("(a", 2, "expected `)`"),
            ("a b", 2, "`b` follows"),
            ("", 0, "ends"),
            ("a +", 3, "ends"),
            ("foo(1)", 0, "no function `foo`"),
            ("abs(1, 2)", 0, "takes 1 arguments, given 2"),
            ("max()", 0, "one or more"),
            ("\"s\"", 0, "`\"` is no part"),
            ("1..2", 0, "no number"),
            ("a, b", 1, "`,` follows"),
            ("abs(1 2)", 6, "expected `,` or `)`"),
        ] {
            let e = Formula::parse(text).unwrap_err();
            assert_eq!(e.at, at, "{text}: {e}");
            assert!(e.to_string().contains(says), "{text}: {e}");
        }
    }

    #[test]
    fn deep_nesting_is_refused_not_overflowed() {
        let nested = |n: usize| {
            [
                "(".repeat(n) + "1" + &")".repeat(n),
                "-".repeat(n) + "1",
                "abs(".repeat(n) + "1" + &")".repeat(n),
                "2^".repeat(n) + "1",
            ]
        };
        // Within the length limit: refused for its depth.
        for text in nested(200) {
            let e = Formula::parse(&text).unwrap_err();
            assert!(e.why.contains("nested deeper"), "{e}");
        }
        // Far beyond it: refused for its length, before any recursion.
        for text in nested(100_000) {
            let e = Formula::parse(&text).unwrap_err();
            assert!(e.why.contains("longer than"), "{e}");
        }
        assert!(Formula::parse(&("(".repeat(MAX_DEPTH) + "1" + &")".repeat(MAX_DEPTH))).is_ok());
        let long = "1".to_string() + &"+1".repeat(100_000);
        assert!(Formula::parse(&long)
            .unwrap_err()
            .why
            .contains("longer than"));
        let ok = "1".to_string() + &"+1".repeat((MAX_TOKENS - 1) / 2);
        assert_eq!(Formula::parse(&ok).unwrap().eval(&|_| None).unwrap(), 500.0);
    }

    #[test]
    fn values_that_are_missing_or_not_finite_are_errors() {
        let f = Formula::parse("b + 1").unwrap();
        assert_eq!(f.eval(&|_| None), Err(FormulaError::Unknown("b".into())));
        let f = Formula::parse("1 / (a - 2)").unwrap();
        assert!(matches!(
            f.eval(&|_| Some(2.0)),
            Err(FormulaError::NotFinite(_))
        ));
        let f = Formula::parse("sqrt(-1)").unwrap();
        assert!(matches!(f.eval(&|_| None), Err(FormulaError::NotFinite(_))));
    }
}
