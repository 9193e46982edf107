//! How a stimulus's blur is made: the methods of the study, named as in specs,
//! protocols and schedules.

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    Conventional,
    Chromablur,
    Reverse,
    RealChange,
}

impl Method {
    /// Scale of the LCA term in the target: 1 natural, −1 reversed, 0 none.
    pub fn lca_scale(self) -> f64 {
        match self {
            Method::Conventional | Method::RealChange => 0.0,
            Method::Chromablur => 1.0,
            Method::Reverse => -1.0,
        }
    }

    /// The method named as in specs, protocols and schedules.
    pub fn parse(name: &str) -> Option<Method> {
        [
            Method::Conventional,
            Method::Chromablur,
            Method::Reverse,
            Method::RealChange,
        ]
        .into_iter()
        .find(|m| m.name() == name)
    }

    pub fn name(self) -> &'static str {
        match self {
            Method::Conventional => "conventional",
            Method::Chromablur => "chromablur",
            Method::Reverse => "reverse",
            Method::RealChange => "real-change",
        }
    }
}
