// Runs the console page's script against a minimal stand-in for the DOM (no browser needed):
//   node tests/console_dom.js PAGE_JS MESSAGES_JSON IDS_JSON
// feeds each message to the page's onMessage() and prints {id: {textContent, hidden, className}} as JSON.
"use strict";
const fs = require("fs");
const vm = require("vm");

const elements = {};
function makeElement(id) {
  return {
    id, textContent: "", className: "", dataset: {}, hidden: false, disabled: false, value: "", checked: false,
    src: "", style: {}, children: [], clientWidth: 0, clientHeight: 0,
    addEventListener() {}, removeAttribute() {}, setAttribute() {}, remove() {}, getContext() { return null; },
    querySelector(sel) { return makeElement(`${id} ${sel}`); },
    appendChild(c) { this.children.push(c); return c; },
    prepend(c) { this.children.unshift(c); },
    get lastChild() { return this.children[this.children.length - 1]; },
    set innerHTML(_) { this.children = []; },
  };
}
const byId = (id) => elements[id] || (elements[id] = makeElement(id));
// the page's markup as it starts: the attributes the script reads before it sets them
const html = fs.readFileSync(process.argv[2].replace(/console\.js$/, "index.html"), "utf8");
for (const m of html.matchAll(/<(\w+)\s+id="([^"]+)"([^>]*)>/g)) {
  const el = byId(m[2]);
  el.hidden = /\shidden(\s|$|>)/.test(` ${m[3]} `);
  const seq = m[3].match(/data-sequence="([^"]*)"/);
  if (seq) el.dataset.sequence = seq[1];
}
const context = {
  document: { getElementById: byId, querySelectorAll: () => [], createElement: makeElement,
              createTextNode: (t) => ({ textContent: t }), activeElement: null, title: "" },
  window: { addEventListener() {}, devicePixelRatio: 1 },
  location: { protocol: "http:", host: "console", hostname: "console" },
  WebSocket: Object.assign(function () { return { send() {}, readyState: 0 }; }, { OPEN: 1 }),
  setTimeout() {}, setInterval() {}, requestAnimationFrame() {}, console,
};
vm.createContext(context);
vm.runInContext(fs.readFileSync(process.argv[2], "utf8"), context);
for (const m of JSON.parse(process.argv[3])) {
  context.message = m;
  vm.runInContext("onMessage(message)", context);
}
const out = {};
for (const id of JSON.parse(process.argv[4])) {
  const el = byId(id);
  out[id] = { textContent: el.textContent, hidden: el.hidden, className: el.className };
}
console.log(JSON.stringify(out));
