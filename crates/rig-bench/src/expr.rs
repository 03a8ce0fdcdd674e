//! Signal expressions and conditions: `abs(x.theta - x.theta_ref)`, `|x.f_est - truth.x.force_true_n|`,
//! `truth.x.force_true_n > 5 and running == 1`, `state(truth.x.statusword) == switch_on_disabled`.
//!
//! Numbers are f64; a comparison or `and` / `or` / `not` is 1 (true) or 0 (false). Names with
//! a dot or one of a table's columns are signals; the CiA 402 state names (`switch_on_disabled`,
//! `operation_enabled`, ...) and `pi` are constants. Functions: `abs`, `sqrt`, `min`, `max`,
//! `state(statusword)` (the CiA 402 state as one of the state constants), `bit(value, n)`.

use std::fmt;

/// The CiA 402 states as the constants `state(sw)` returns (statusword bits 0-3, 5, 6): each
/// [`rig_cia402::PowerState::name`] with its number, in [`rig_cia402::PowerState::ALL`] order.
pub const STATES: [(&str, f64); 8] = {
    let mut out = [("", 0.0); 8];
    let mut i = 0;
    while i < out.len() {
        out[i] = (rig_cia402::PowerState::ALL[i].name(), i as f64);
        i += 1;
    }
    out
};

/// The CiA 402 state of a statusword (the number of one of [`STATES`]); NaN for a
/// statusword that is not a state.
pub fn cia402_state(sw: f64) -> f64 {
    if !sw.is_finite() || sw < 0.0 {
        return f64::NAN;
    }
    let sw = sw as u32;
    match (sw & 0x4F, sw & 0x6F) {
        (0x00, _) => 0.0,
        (0x40, _) => 1.0,
        (_, 0x21) => 2.0,
        (_, 0x23) => 3.0,
        (_, 0x27) => 4.0,
        (_, 0x07) => 5.0,
        (0x0F, _) => 6.0,
        (0x08, _) => 7.0,
        _ => f64::NAN,
    }
}

/// A parsed expression.
#[derive(Debug, Clone, PartialEq)]
pub enum Expr {
    /// A number.
    Num(f64),
    /// A signal by name (resolved against a table when evaluated).
    Signal(String),
    /// A unary operation.
    Unary(UnOp, Box<Expr>),
    /// A binary operation.
    Binary(BinOp, Box<Expr>, Box<Expr>),
    /// A function call.
    Call(Func, Vec<Expr>),
}

/// Unary operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnOp {
    /// `-x`
    Neg,
    /// `not x`
    Not,
}

/// Binary operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinOp {
    /// `+`
    Add,
    /// `-`
    Sub,
    /// `*`
    Mul,
    /// `/`
    Div,
    /// `<`
    Lt,
    /// `<=`
    Le,
    /// `>`
    Gt,
    /// `>=`
    Ge,
    /// `==`
    Eq,
    /// `!=`
    Ne,
    /// `and`
    And,
    /// `or`
    Or,
}

/// Functions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Func {
    /// `abs(x)`
    Abs,
    /// `sqrt(x)`
    Sqrt,
    /// `min(a, b)`
    Min,
    /// `max(a, b)`
    Max,
    /// `state(statusword)`
    State,
    /// `bit(value, n)`
    Bit,
}

impl Func {
    fn parse(name: &str) -> Option<(Func, usize)> {
        Some(match name {
            "abs" => (Func::Abs, 1),
            "sqrt" => (Func::Sqrt, 1),
            "min" => (Func::Min, 2),
            "max" => (Func::Max, 2),
            "state" => (Func::State, 1),
            "bit" => (Func::Bit, 2),
            _ => return None,
        })
    }
}

/// An expression that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("expression {text:?}: {problem} at character {pos}")]
pub struct ExprError {
    /// The expression.
    pub text: String,
    /// Where (0-based character).
    pub pos: usize,
    /// What is wrong.
    pub problem: String,
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Num(f64),
    Name(String),
    Op(&'static str),
}

fn lex(text: &str) -> Result<Vec<(usize, Tok)>, ExprError> {
    let err = |pos: usize, problem: String| ExprError {
        text: text.to_string(),
        pos,
        problem,
    };
    let chars: Vec<char> = text.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if c.is_whitespace() {
            i += 1;
            continue;
        }
        let start = i;
        if c.is_ascii_digit() || (c == '.' && chars.get(i + 1).is_some_and(char::is_ascii_digit)) {
            while i < chars.len()
                && (chars[i].is_ascii_digit()
                    || chars[i] == '.'
                    || chars[i] == 'e'
                    || chars[i] == 'E'
                    || ((chars[i] == '-' || chars[i] == '+') && matches!(chars[i - 1], 'e' | 'E')))
            {
                i += 1;
            }
            let s: String = chars[start..i].iter().collect();
            let v = s
                .parse::<f64>()
                .map_err(|_| err(start, format!("{s:?} is not a number")))?;
            out.push((start, Tok::Num(v)));
            continue;
        }
        if c.is_ascii_alphabetic() || c == '_' {
            while i < chars.len()
                && (chars[i].is_ascii_alphanumeric() || chars[i] == '_' || chars[i] == '.')
            {
                i += 1;
            }
            out.push((start, Tok::Name(chars[start..i].iter().collect())));
            continue;
        }
        let two: String = chars[i..(i + 2).min(chars.len())].iter().collect();
        let op = match two.as_str() {
            "<=" => Some("<="),
            ">=" => Some(">="),
            "==" => Some("=="),
            "!=" => Some("!="),
            "&&" => Some("and"),
            "||" => Some("or"),
            _ => None,
        };
        if let Some(op) = op {
            out.push((start, Tok::Op(op)));
            i += 2;
            continue;
        }
        let op = match c {
            '+' => "+",
            '-' => "-",
            '*' => "*",
            '/' => "/",
            '<' => "<",
            '>' => ">",
            '(' => "(",
            ')' => ")",
            ',' => ",",
            '|' => "|",
            '!' => "not",
            _ => return Err(err(start, format!("unexpected {c:?}"))),
        };
        out.push((start, Tok::Op(op)));
        i += 1;
    }
    Ok(out)
}

struct Parser<'a> {
    text: &'a str,
    toks: Vec<(usize, Tok)>,
    i: usize,
}

impl Parser<'_> {
    fn err(&self, problem: impl Into<String>) -> ExprError {
        ExprError {
            text: self.text.to_string(),
            pos: self
                .toks
                .get(self.i)
                .map_or(self.text.chars().count(), |t| t.0),
            problem: problem.into(),
        }
    }

    fn peek_op(&self) -> Option<&'static str> {
        match self.toks.get(self.i) {
            Some((_, Tok::Op(o))) => Some(o),
            Some((_, Tok::Name(n))) if n == "and" => Some("and"),
            Some((_, Tok::Name(n))) if n == "or" => Some("or"),
            Some((_, Tok::Name(n))) if n == "not" => Some("not"),
            _ => None,
        }
    }

    fn expect(&mut self, op: &str) -> Result<(), ExprError> {
        if self.peek_op() == Some(op) {
            self.i += 1;
            Ok(())
        } else {
            Err(self.err(format!("expected `{op}`")))
        }
    }

    fn or(&mut self) -> Result<Expr, ExprError> {
        let mut l = self.and()?;
        while self.peek_op() == Some("or") {
            self.i += 1;
            l = Expr::Binary(BinOp::Or, Box::new(l), Box::new(self.and()?));
        }
        Ok(l)
    }

    fn and(&mut self) -> Result<Expr, ExprError> {
        let mut l = self.cmp()?;
        while self.peek_op() == Some("and") {
            self.i += 1;
            l = Expr::Binary(BinOp::And, Box::new(l), Box::new(self.cmp()?));
        }
        Ok(l)
    }

    fn cmp(&mut self) -> Result<Expr, ExprError> {
        let l = self.sum()?;
        let op = match self.peek_op() {
            Some("<") => BinOp::Lt,
            Some("<=") => BinOp::Le,
            Some(">") => BinOp::Gt,
            Some(">=") => BinOp::Ge,
            Some("==") => BinOp::Eq,
            Some("!=") => BinOp::Ne,
            _ => return Ok(l),
        };
        self.i += 1;
        Ok(Expr::Binary(op, Box::new(l), Box::new(self.sum()?)))
    }

    fn sum(&mut self) -> Result<Expr, ExprError> {
        let mut l = self.prod()?;
        loop {
            let op = match self.peek_op() {
                Some("+") => BinOp::Add,
                Some("-") => BinOp::Sub,
                _ => return Ok(l),
            };
            self.i += 1;
            l = Expr::Binary(op, Box::new(l), Box::new(self.prod()?));
        }
    }

    fn prod(&mut self) -> Result<Expr, ExprError> {
        let mut l = self.unary()?;
        loop {
            let op = match self.peek_op() {
                Some("*") => BinOp::Mul,
                Some("/") => BinOp::Div,
                _ => return Ok(l),
            };
            self.i += 1;
            l = Expr::Binary(op, Box::new(l), Box::new(self.unary()?));
        }
    }

    fn unary(&mut self) -> Result<Expr, ExprError> {
        match self.peek_op() {
            Some("-") => {
                self.i += 1;
                Ok(Expr::Unary(UnOp::Neg, Box::new(self.unary()?)))
            }
            Some("not") => {
                self.i += 1;
                Ok(Expr::Unary(UnOp::Not, Box::new(self.unary()?)))
            }
            _ => self.atom(),
        }
    }

    fn atom(&mut self) -> Result<Expr, ExprError> {
        let Some((_, tok)) = self.toks.get(self.i).cloned() else {
            return Err(self.err("unexpected end"));
        };
        match tok {
            Tok::Num(v) => {
                self.i += 1;
                Ok(Expr::Num(v))
            }
            Tok::Op("(") => {
                self.i += 1;
                let e = self.or()?;
                self.expect(")")?;
                Ok(e)
            }
            Tok::Op("|") => {
                self.i += 1;
                let e = self.sum()?;
                self.expect("|")?;
                Ok(Expr::Call(Func::Abs, vec![e]))
            }
            Tok::Name(n) => {
                self.i += 1;
                if self.peek_op() == Some("(") {
                    let Some((f, arity)) = Func::parse(&n) else {
                        self.i -= 1;
                        return Err(self.err(format!(
                            "unknown function `{n}` (abs, sqrt, min, max, state, bit)"
                        )));
                    };
                    self.i += 1;
                    let mut args = vec![self.or()?];
                    while self.peek_op() == Some(",") {
                        self.i += 1;
                        args.push(self.or()?);
                    }
                    self.expect(")")?;
                    if args.len() != arity {
                        return Err(self.err(format!("`{n}` takes {arity} argument(s)")));
                    }
                    return Ok(Expr::Call(f, args));
                }
                if let Some((_, v)) = STATES.iter().find(|(s, _)| *s == n) {
                    return Ok(Expr::Num(*v));
                }
                match n.as_str() {
                    "pi" => Ok(Expr::Num(std::f64::consts::PI)),
                    "true" => Ok(Expr::Num(1.0)),
                    "false" => Ok(Expr::Num(0.0)),
                    _ => Ok(Expr::Signal(n)),
                }
            }
            Tok::Op(o) => Err(self.err(format!("unexpected `{o}`"))),
        }
    }
}

impl Expr {
    /// Parses an expression or condition.
    pub fn parse(text: &str) -> Result<Expr, ExprError> {
        let mut p = Parser {
            text,
            toks: lex(text)?,
            i: 0,
        };
        let e = p.or()?;
        if p.i < p.toks.len() {
            return Err(p.err("unexpected text after the expression"));
        }
        Ok(e)
    }

    /// Every signal name the expression reads, in order of appearance.
    pub fn signals(&self) -> Vec<&str> {
        let mut v = Vec::new();
        self.walk(&mut |e| {
            if let Expr::Signal(s) = e {
                if !v.contains(&s.as_str()) {
                    v.push(s.as_str());
                }
            }
        });
        v
    }

    fn walk<'a>(&'a self, f: &mut impl FnMut(&'a Expr)) {
        f(self);
        match self {
            Expr::Num(_) | Expr::Signal(_) => {}
            Expr::Unary(_, a) => a.walk(f),
            Expr::Binary(_, a, b) => {
                a.walk(f);
                b.walk(f);
            }
            Expr::Call(_, args) => args.iter().for_each(|a| a.walk(f)),
        }
    }

    /// Evaluates with `get` giving each signal's value (NaN if it has none).
    pub fn eval(&self, get: &dyn Fn(&str) -> f64) -> f64 {
        let b = |x: bool| if x { 1.0 } else { 0.0 };
        match self {
            Expr::Num(v) => *v,
            Expr::Signal(s) => get(s),
            Expr::Unary(UnOp::Neg, a) => -a.eval(get),
            Expr::Unary(UnOp::Not, a) => b(a.eval(get) == 0.0),
            Expr::Binary(op, l, r) => {
                let (x, y) = (l.eval(get), r.eval(get));
                match op {
                    BinOp::Add => x + y,
                    BinOp::Sub => x - y,
                    BinOp::Mul => x * y,
                    BinOp::Div => x / y,
                    BinOp::Lt => b(x < y),
                    BinOp::Le => b(x <= y),
                    BinOp::Gt => b(x > y),
                    BinOp::Ge => b(x >= y),
                    BinOp::Eq => b(x == y),
                    BinOp::Ne => b(x != y),
                    BinOp::And => b(x != 0.0 && y != 0.0),
                    BinOp::Or => b(x != 0.0 || y != 0.0),
                }
            }
            Expr::Call(f, args) => {
                let a = |i: usize| args.get(i).map_or(f64::NAN, |e| e.eval(get));
                match f {
                    Func::Abs => a(0).abs(),
                    Func::Sqrt => a(0).sqrt(),
                    Func::Min => a(0).min(a(1)),
                    Func::Max => a(0).max(a(1)),
                    Func::State => cia402_state(a(0)),
                    Func::Bit => {
                        let (v, n) = (a(0), a(1));
                        if v.is_finite() && v >= 0.0 && (0.0..64.0).contains(&n) {
                            b((v as u64 >> n as u32) & 1 == 1)
                        } else {
                            f64::NAN
                        }
                    }
                }
            }
        }
    }

    /// For a comparison, its left side (the value to report in a violation).
    pub fn lhs(&self) -> &Expr {
        match self {
            Expr::Binary(
                BinOp::Lt | BinOp::Le | BinOp::Gt | BinOp::Ge | BinOp::Eq | BinOp::Ne,
                l,
                _,
            ) => l,
            e => e,
        }
    }
}

impl fmt::Display for Expr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Expr::Num(v) => write!(f, "{v}"),
            Expr::Signal(s) => write!(f, "{s}"),
            Expr::Unary(UnOp::Neg, a) => write!(f, "-({a})"),
            Expr::Unary(UnOp::Not, a) => write!(f, "not ({a})"),
            Expr::Binary(op, l, r) => {
                let o = match op {
                    BinOp::Add => "+",
                    BinOp::Sub => "-",
                    BinOp::Mul => "*",
                    BinOp::Div => "/",
                    BinOp::Lt => "<",
                    BinOp::Le => "<=",
                    BinOp::Gt => ">",
                    BinOp::Ge => ">=",
                    BinOp::Eq => "==",
                    BinOp::Ne => "!=",
                    BinOp::And => "and",
                    BinOp::Or => "or",
                };
                write!(f, "({l} {o} {r})")
            }
            Expr::Call(func, args) => {
                let n = match func {
                    Func::Abs => "abs",
                    Func::Sqrt => "sqrt",
                    Func::Min => "min",
                    Func::Max => "max",
                    Func::State => "state",
                    Func::Bit => "bit",
                };
                write!(f, "{n}(")?;
                for (i, a) in args.iter().enumerate() {
                    if i > 0 {
                        write!(f, ", ")?;
                    }
                    write!(f, "{a}")?;
                }
                write!(f, ")")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(text: &str, vals: &[(&str, f64)]) -> f64 {
        Expr::parse(text)
            .unwrap()
            .eval(&|s| vals.iter().find(|(n, _)| *n == s).map_or(f64::NAN, |v| v.1))
    }

    #[test]
    fn arithmetic_precedence_and_abs_bars() {
        assert_eq!(ev("1 + 2 * 3", &[]), 7.0);
        assert_eq!(ev("(1 + 2) * 3", &[]), 9.0);
        assert_eq!(ev("-2 - -3", &[]), 1.0);
        assert_eq!(ev("|x.a - x.b|", &[("x.a", 1.0), ("x.b", 4.0)]), 3.0);
        assert_eq!(ev("abs(x.a) + max(1, 2e0)", &[("x.a", -1.5)]), 3.5);
        assert_eq!(ev("1e-3 * 1000", &[]), 1.0);
    }

    #[test]
    fn conditions_and_states() {
        assert_eq!(ev("x.a > 1 and x.a < 3", &[("x.a", 2.0)]), 1.0);
        assert_eq!(ev("x.a > 1 and x.a < 3", &[("x.a", 3.0)]), 0.0);
        assert_eq!(ev("not (x.a == 3) or 0", &[("x.a", 3.0)]), 0.0);
        // 0x0027 operation enabled, 0x0040 switch on disabled, 0x0008 fault, 0x0007 quick stop.
        assert_eq!(ev("state(sw) == operation_enabled", &[("sw", 39.0)]), 1.0);
        assert_eq!(ev("state(sw) == switch_on_disabled", &[("sw", 64.0)]), 1.0);
        assert_eq!(ev("state(sw)", &[("sw", 8.0)]), 7.0);
        assert_eq!(ev("state(sw)", &[("sw", 7.0)]), 5.0);
        assert_eq!(ev("bit(sw, 3)", &[("sw", 8.0)]), 1.0);
    }

    #[test]
    fn signals_are_listed_once() {
        let e = Expr::parse("abs(truth.x.theta - x.theta) + x.theta").unwrap();
        assert_eq!(e.signals(), vec!["truth.x.theta", "x.theta"]);
    }

    #[test]
    fn errors_name_the_position() {
        let e = Expr::parse("x.a + * 2").unwrap_err();
        assert_eq!(e.pos, 6, "{e}");
        let e = Expr::parse("foo(1)").unwrap_err();
        assert!(e.problem.contains("unknown function"), "{e}");
        assert!(Expr::parse("(1 + 2").is_err());
        assert!(Expr::parse("1 2").is_err());
        assert!(Expr::parse("x # 2").is_err());
        assert!(Expr::parse("").is_err());
    }
}
