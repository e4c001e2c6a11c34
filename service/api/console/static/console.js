// The drivebench operator console: signs in, routes between the benches, runs and run pages.
// Vanilla ES modules, no build step; talks only to the JSON API of the service that serves it.

import { ApiError, api, detailText, forgetToken, hooks, me, setToken, token } from "./api.js";
import { benchesPage } from "./benches.js";
import { $, h, notice, put } from "./dom.js";
import { runPage } from "./run.js";
import { runsPage } from "./runs.js";

function signIn(message = "") {
  const dlg = $("#login");
  $("#login-error").textContent = message && token() ? message : "";
  if (!dlg.open) dlg.showModal();
}

async function checkToken() {
  const who = await api("/whoami");
  me.name = who.name;
  me.role = who.role;
  $("#who").textContent =
    `${who.name} (${who.role}${who.role === "operator" ? "" : ", read only"})`;
  $("#logout").hidden = false;
}

function setupLogin() {
  $("#login-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    setToken($("#token").value.trim());
    try {
      await checkToken();
      $("#login").close();
      $("#token").value = "";
      route();
    } catch (e) {
      forgetToken();
      $("#login-error").textContent = e instanceof ApiError ? detailText(e.detail) : e.message;
    }
  });
  $("#login").addEventListener("cancel", (ev) => ev.preventDefault());
  $("#logout").addEventListener("click", () => {
    forgetToken();
    location.reload();
  });
}

let page = null;

async function route() {
  page?.stop();
  page = null;
  const main = $("#main");
  if (!token()) {
    put(main);
    signIn();
    return;
  }
  if (!me.role) {
    try {
      await checkToken();
    } catch {
      return;
    }
  }
  const hash = location.hash || "#/benches";
  const run = hash.match(/^#\/runs\/(\d+)(?:\/point\/(\d+))?/);
  for (const a of document.querySelectorAll("[data-nav]")) {
    a.classList.toggle("active", hash.startsWith(`#/${a.dataset.nav}`));
  }
  try {
    if (run) page = runPage(main, Number(run[1]), run[2] == null ? null : Number(run[2]));
    else if (hash.startsWith("#/runs")) page = await runsPage(main);
    else page = benchesPage(main);
  } catch (e) {
    put(main, h("p", { class: "error" }, e.message));
  }
}

hooks.unauthorized = signIn;
hooks.failed = (text) => notice(text, "bad");
setupLogin();
window.addEventListener("hashchange", route);
route();
