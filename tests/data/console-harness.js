// Runs the operator console's script in Node against a real daemon, with just enough
// of a DOM for it: `node console-harness.js CONSOLE_JS BASE_URL QUERY WAIT_MS`.
// Prints one JSON object: the header pill, the results gallery's captions, and every
// script error (uncaught exceptions, unhandled rejections, `error` events).
"use strict";

const fs = require("fs");
const [, , scriptPath, base, query, waitMs] = process.argv;
const errors = [];
process.on("uncaughtException", (e) => errors.push("uncaught: " + e.message));
process.on("unhandledRejection", (e) => errors.push("unhandled rejection: " + ((e && e.message) || e)));

class Node {}
class Text extends Node {
  constructor(t) { super(); this.textContent = t; }
}
class Element extends Node {
  constructor(tag) {
    super();
    this.tagName = tag;
    this.children = [];
    this.attrs = {};
    this.dataset = {};
    this.style = {};
    this.className = "";
    this.hidden = false;
    this.parent = null;
    this._text = "";
    // A form's controls, made on first use.
    this.elements = new Proxy({}, { get: (t, k) => (t[k] = t[k] || new Element("input")) });
  }
  get textContent() { return this._text + this.children.map((c) => c.textContent).join(""); }
  set textContent(t) { this._text = String(t); this.children = []; }
  setAttribute(k, v) {
    this.attrs[k] = v;
    if (k.startsWith("data-")) this.dataset[k.slice(5)] = v;
    if (k === "id") byId.set(v, this);
    if (k === "src") this.src = v;
  }
  addEventListener() {}
  append(...cs) { for (const c of cs) { c.parent = this; this.children.push(c); } }
  replaceChildren(...cs) { this.children = []; this._text = ""; this.append(...cs); }
  closest() { return this.parent; }
  querySelectorAll() { return []; }
  find(pred) {
    const out = [];
    const walk = (e) => { if (pred(e)) out.push(e); (e.children || []).forEach(walk); };
    walk(this);
    return out;
  }
}

const byId = new Map();
const selectors = new Map();
const document = {
  getElementById(id) {
    if (!byId.has(id)) { const e = new Element("div"); e.attrs.id = id; byId.set(id, e); }
    return byId.get(id);
  },
  querySelector(sel) {
    if (!selectors.has(sel)) selectors.set(sel, new Element("tbody"));
    return selectors.get(sel);
  },
  querySelectorAll() { return []; },
  createElement(tag) { return new Element(tag); },
  createTextNode(t) { return new Text(t); },
};
document.getElementById("health").className = "pill";

const windowListeners = {};
const href = base + "/" + query;
Object.assign(globalThis, {
  Node,
  document,
  window: { addEventListener: (k, f) => { windowListeners[k] = f; } },
  location: { search: query, href },
  history: { replaceState() {} },
  sessionStorage: { getItem: () => null, setItem() {} },
  prompt: () => null,
  alert: (m) => errors.push("alert: " + m),
  setInterval: () => 0,
  EventSource: class {
    constructor() { setTimeout(() => this.onopen && this.onopen(), 10); }
    addEventListener() {}
  },
});
const realFetch = globalThis.fetch;
globalThis.fetch = (path, opts) => realFetch(new URL(path, base), opts);

try {
  // The page's own script, as the browser runs it (a classic script in the global scope).
  new Function(fs.readFileSync(scriptPath, "utf8"))();
} catch (e) {
  errors.push("at load: " + e.message);
  if (windowListeners.error) windowListeners.error({ message: e.message });
}

setTimeout(() => {
  const pill = document.getElementById("health");
  const captions = document.getElementById("results")
    .find((e) => e.tagName === "figcaption")
    .map((e) => e.textContent);
  console.log(JSON.stringify({ health: pill.textContent, health_class: pill.className, captions, errors }));
  process.exit(0);
}, Number(waitMs));
