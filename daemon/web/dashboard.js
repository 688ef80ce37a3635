// coild dashboard: JSON-RPC 2.0 over the WebSocket at /ws (the same API as the TCP port, see
// daemon/API.md). The page only calls the API and shows what it answers: every write goes to
// coild, which alone decides (control lock, limits, faults); a refusal is shown as coild gives it.
"use strict";

(() => {
  const AXES = ["x", "y", "z"];
  const POLL_MS = 500;            // facility.status and magnetometer.read, ~2 Hz
  const SWEEP_POLL_MS = 2000;     // sweep.status (sweep.progress notifications come in between)
  const HISTORY_S = 600;          // the plots hold the last 10 minutes (coild's /history too)
  const EVENTS_KEPT = 10;          // refusals and results listed under the controls
  const STALE_MS = 3000;          // no status for this long: the numbers are greyed out
  const CALL_TIMEOUT_MS = 20000;
  const WRITE_TIMEOUT_MS = 30000;
  const BACKOFF_MIN_MS = 500;
  const BACKOFF_MAX_MS = 10000;
  const RENEW_MAX_MS = 10000;     // control.renew at least this often while the page holds control
  const TOPICS = ["status", "faults", "sweep", "profile"];
  const COLORS = { x: "#c62828", y: "#2e7d32", z: "#1565c0" };

  const $ = (id) => document.getElementById(id);

  // ---------------------------------------------------------------- formatting
  const nfCache = new Map();
  function numberFormat(digits) {
    if (!nfCache.has(digits)) {
      nfCache.set(digits, new Intl.NumberFormat("en-US", {
        minimumFractionDigits: digits, maximumFractionDigits: digits, useGrouping: true,
      }));
    }
    return nfCache.get(digits);
  }
  const isNum = (v) => typeof v === "number" && Number.isFinite(v);
  // Thin-space digit groups and a real minus sign: 44 003.2, −5 000.0.
  function fmt(v, digits) {
    if (!isNum(v)) return "—";
    let s = numberFormat(digits).format(v);
    if (/^-[0.,]*$/.test(s)) s = s.slice(1);  // −0.00: a value that rounds to zero has no sign
    return s.replace(/,/g, "\u2009").replace(/^-/, "\u2212");
  }
  function fmtSigned(v, digits) {
    if (!isNum(v)) return "—";
    return (v > 0 ? "+" : "") + fmt(v, digits);
  }
  function fmtDuration(s) {
    if (!isNum(s)) return "—";
    if (s < 1e-3) return `${fmt(s * 1e6, 1)} µs`;
    if (s < 1) return `${fmt(s * 1e3, 2)} ms`;
    return `${fmt(s, 2)} s`;
  }
  function fmtVec(v, digits, unit) {
    if (!Array.isArray(v)) return "—";
    return `[${v.map((x) => fmt(x, digits)).join(", ")}]${unit ? " " + unit : ""}`;
  }
  function magnitude(v) {
    if (!Array.isArray(v) || !v.every(isNum)) return null;
    return Math.hypot(v[0], v[1], v[2]);
  }
  function clock(date) {
    return date.toISOString().slice(11, 19);
  }
  function utcTime(iso) {
    const t = Date.parse(iso);
    return Number.isNaN(t) ? String(iso) : `${clock(new Date(t))} UTC`;
  }
  function setNum(id, v, digits, text) {
    const e = $(id);
    if (!e) return;
    e.textContent = text !== undefined ? text : fmt(v, digits);
    e.dataset.value = isNum(v) ? String(v) : "";
  }
  function el(tag, attrs, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === "class") e.className = v;
      else if (k === "text") e.textContent = v;
      else e.setAttribute(k, v);
    }
    for (const c of children) {
      if (c === null || c === undefined) continue;
      e.append(c instanceof Node ? c : document.createTextNode(String(c)));
    }
    return e;
  }
  function kv(key, value) {
    return [el("span", { class: "k" }, key + " "), el("span", { class: "v" }, value)];
  }
  function lines(container, rows) {
    container.replaceChildren();
    rows.forEach((parts, i) => {
      if (i) container.append(el("br"));
      parts.forEach((p, j) => {
        if (j) container.append(" · ");
        container.append(...(Array.isArray(p) ? p : [p]));
      });
    });
  }

  // ---------------------------------------------------------------- state
  const S = {
    ws: null,
    ready: false,              // hello received and (if required) authenticated
    session: null,
    hello: null,
    waitingToken: false,       // auth required and no token given: wait for the operator
    nextId: 1,
    pending: new Map(),
    backoffMs: BACKOFF_MIN_MS,
    reconnectAt: 0,
    reconnectTimer: null,
    owner: null,               // this connection's owner, as confirmed by control.acquire
    rejoinOwner: null,         // the owner this page took control as (rejoined on reconnect)
    status: null,
    statusAt: 0,
    describe: null,
    magNames: [],
    magUnits: {},              // name -> "nT" (calibrated) or "EU", from /history or a reading
    mags: {},                  // name -> {result|error, at}
    magInflight: new Set(),
    statusInflight: false,
    renewInflight: false,
    lastRenew: 0,
    sweep: undefined,          // undefined: not asked yet; null: no sweep started
    sweepInflight: false,
    lastSweepPoll: 0,
    profiles: {},              // profile_id -> profile.list entry
    profileListInflight: false,
    prefilled: false,
    history: [],
    windowS: 60,               // the plots' window: 1 or 10 minutes (the selector above them)
    charts: null,
    pollTimer: null,
    tick: 0,
  };

  // ---------------------------------------------------------------- JSON-RPC over WebSocket
  class RpcError extends Error {
    constructor(method, error) {
      super(error.message || "error");
      this.method = method;
      this.code = error.code;
      this.data = error.data || {};
    }
  }

  function wsUrl() {
    return `${location.protocol === "https:" ? "wss:" : "ws:"}//${location.host}/ws`;
  }

  function call(method, params, timeoutMs = CALL_TIMEOUT_MS) {
    return new Promise((resolve, reject) => {
      if (!S.ws || S.ws.readyState !== WebSocket.OPEN) {
        reject(new RpcError(method, { code: null, message: "not connected to coild" }));
        return;
      }
      const id = S.nextId++;
      const msg = { jsonrpc: "2.0", id, method };
      if (params !== undefined) msg.params = params;
      const timer = setTimeout(() => {
        S.pending.delete(id);
        reject(new RpcError(method, { code: null, message: `no reply within ${timeoutMs / 1000} s` }));
      }, timeoutMs);
      S.pending.set(id, { resolve, reject, method, timer });
      S.ws.send(JSON.stringify(msg));
    });
  }

  function connect() {
    clearTimeout(S.reconnectTimer);
    S.reconnectTimer = null;
    S.reconnectAt = 0;
    if (S.ws) return;
    setConn("wait", "connecting…");
    let ws;
    try {
      ws = new WebSocket(wsUrl());
    } catch (e) {
      setConn("bad", `cannot connect: ${e.message}`);
      scheduleReconnect();
      return;
    }
    S.ws = ws;
    ws.onopen = () => setConn("wait", "connected, waiting for hello…");
    ws.onmessage = (ev) => {
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch (e) {
        console.warn("coild sent a frame that is not JSON", ev.data);
        return;
      }
      for (const m of Array.isArray(msg) ? msg : [msg]) handleMessage(m);
    };
    ws.onclose = (ev) => {
      if (S.ws !== ws) return;
      S.ws = null;
      S.ready = false;
      S.hello = null;
      stopPolling();
      for (const [, p] of S.pending) {
        clearTimeout(p.timer);
        p.reject(new RpcError(p.method, { code: null, message: "the connection to coild was lost" }));
      }
      S.pending.clear();
      S.magInflight.clear();
      S.statusInflight = S.sweepInflight = S.profileListInflight = S.renewInflight = false;
      S.owner = null;
      document.body.classList.add("disconnected");
      // No link, no state: the last one known stays in the tooltip only.
      const state = $("state");
      state.title = S.status ? `last known: ${S.status.state}` : "";
      state.textContent = "no link";
      state.dataset.state = "unknown";
      renderControl();
      if (S.waitingToken) {
        setConn("bad", "disconnected: enter the API token");
        return;
      }
      scheduleReconnect(ev.code);
    };
    ws.onerror = () => { /* onclose follows */ };
  }

  function scheduleReconnect() {
    const delay = Math.round(S.backoffMs * (0.8 + 0.4 * Math.random()));
    S.backoffMs = Math.min(BACKOFF_MAX_MS, S.backoffMs * 2);
    S.reconnectAt = Date.now() + delay;
    S.reconnectTimer = setTimeout(connect, delay);
    showReconnect();
  }

  function showReconnect() {
    if (!S.reconnectAt) return;
    const left = Math.max(0, (S.reconnectAt - Date.now()) / 1000);
    setConn("bad", `disconnected; retrying in ${left.toFixed(0)} s`);
  }

  function handleMessage(m) {
    if (m && m.method !== undefined && m.id === undefined) {
      handleNotification(m.method, m.params || {});
      return;
    }
    if (m && m.id !== undefined && m.id !== null && S.pending.has(m.id)) {
      const p = S.pending.get(m.id);
      S.pending.delete(m.id);
      clearTimeout(p.timer);
      if (m.error) p.reject(new RpcError(p.method, m.error));
      else p.resolve(m.result);
      return;
    }
    if (m && m.error) {
      // id null: e.g. -32011 busy (too many clients) before the server closes the connection.
      showBanner("bad", `coild: ${m.error.message}${m.error.data && m.error.data.reason ? ` (${m.error.data.reason})` : ""}`);
    }
  }

  function handleNotification(method, params) {
    switch (method) {
      case "hello":
        onHello(params);
        break;
      case "status":
        applyStatus(params);
        break;
      case "fault":
        refreshFaults();
        break;
      case "sweep.progress":
        S.sweep = params;
        renderSweep();
        break;
      case "profile.progress":
        if (S.status) S.status.profile = params;
        renderProfile(params);
        break;
      default:
        break;
    }
  }

  function onHello(h) {
    S.hello = h;
    S.session = h.session;
    $("server").textContent = `${h.server || "coild"} ${h.version || ""} · API ${h.api_version} · session ${h.session}`;
    if (h.auth_required) {
      $("auth-form").hidden = false;
      if ($("token").value) {
        authenticate();
      } else {
        S.waitingToken = true;
        setConn("wait", "authentication required");
        showBanner("warn", "coild requires an API token: enter it at the top right and press Authenticate.");
        $("token").focus();
      }
    } else {
      $("auth-form").hidden = true;
      start();
    }
  }

  async function authenticate() {
    const token = $("token").value;
    if (!S.ws) {
      // Closed while waiting (coild's auth timeout): connect again; hello sends the token.
      S.waitingToken = false;
      S.backoffMs = BACKOFF_MIN_MS;
      connect();
      return;
    }
    if (!S.hello) return;   // hello arrives soon and sends it
    S.waitingToken = false;
    setConn("wait", "authenticating…");
    try {
      await call("auth", { token });
      showBanner(null);
      start();
    } catch (e) {
      S.waitingToken = true;
      $("token").value = "";
      const left = e.data && e.data.attempts_left !== undefined ? ` (${e.data.attempts_left} attempts left)` : "";
      showBanner("bad", `auth refused: ${e.message}${left}`);
      setConn("bad", "not authenticated");
    }
  }

  async function start() {
    S.ready = true;
    S.backoffMs = BACKOFF_MIN_MS;
    document.body.classList.remove("disconnected");
    setConn("ok", "connected");
    showBanner(null);
    try {
      await call("subscribe", { topics: TOPICS });
    } catch (e) {
      console.warn("subscribe", e);
    }
    try {
      S.describe = await call("coil.describe");
    } catch (e) {
      console.warn("coil.describe", e);
    }
    await loadHistory();
    await pollStatus();
    await rejoinControl();
    refreshFaults();
    pollSweep(true);
    startPolling();
  }

  // On a new connection the page is nobody until it names itself. If it held control before the
  // connection dropped and that owner still holds it, it joins it again (an acquire of the same
  // owner only renews); if the lock has gone or changed hands meanwhile, it says so.
  async function rejoinControl() {
    const owner = S.rejoinOwner;
    if (!owner) return;
    const ctl = S.status && S.status.control;
    if (ctl && ctl.owner === owner) {
      try {
        await call("control.acquire", { owner });
        S.owner = owner;
        showResult(`rejoined control as ${owner} after reconnecting`);
      } catch (e) {
        S.rejoinOwner = null;
        showRefusal("control.acquire", e);
      }
    } else {
      S.rejoinOwner = null;
      showResult(ctl ? `control passed to ${ctl.owner} while the page was disconnected`
                     : `control (${owner}) ended while the page was disconnected`);
    }
    renderControl();
  }

  // ---------------------------------------------------------------- polling
  function startPolling() {
    stopPolling();
    S.pollTimer = setInterval(pollTick, POLL_MS);
  }
  function stopPolling() {
    clearInterval(S.pollTimer);
    S.pollTimer = null;
  }

  function pollTick() {
    S.tick++;
    if (!S.ready) return;
    pollStatus();
    pollMagnetometers();
    pollSweep(false);
    renewControl();
    if (S.tick % 2 === 0) updateCharts();
    renderTimes();
  }

  async function pollStatus() {
    if (S.statusInflight) return;
    S.statusInflight = true;
    try {
      applyStatus(await call("facility.status"));
    } catch (e) {
      if (e.code !== null) console.warn("facility.status", e);
    } finally {
      S.statusInflight = false;
    }
  }

  function pollMagnetometers() {
    for (const name of S.magNames) {
      if (S.magInflight.has(name)) continue;
      S.magInflight.add(name);
      call("magnetometer.read", { name, samples: 1, timeout_s: 2 })
        .then((r) => { S.mags[name] = { result: r, at: Date.now() }; })
        .catch((e) => { S.mags[name] = { error: e, at: Date.now() }; })
        .finally(() => { S.magInflight.delete(name); renderMagnetometer(name); });
    }
  }

  async function pollSweep(force) {
    if (S.sweepInflight) return;
    if (!force && Date.now() - S.lastSweepPoll < SWEEP_POLL_MS) return;
    S.sweepInflight = true;
    S.lastSweepPoll = Date.now();
    try {
      S.sweep = await call("sweep.status");
    } catch (e) {
      if (e.code === -32012) S.sweep = null;  // no sweep has been started
    } finally {
      S.sweepInflight = false;
      renderSweep();
    }
  }

  // Every request of the owner renews its lease, so the polling alone keeps it; control.renew
  // says so explicitly (a third of a short lease, at most every 10 s) and brings the new expiry.
  async function renewControl() {
    const ctl = S.status && S.status.control;
    if (!holdsControl(ctl) || S.renewInflight || ctl.expires === null) return;
    const every = Math.min(RENEW_MAX_MS, Math.max(1000, (ctl.lease_s || 0) * 1000 / 3));
    if (Date.now() - S.lastRenew < every) return;
    S.renewInflight = true;
    S.lastRenew = Date.now();
    try {
      const r = await call("control.renew");
      if (S.status && r.holder) S.status.control = r.holder;
    } catch (e) {
      if (e.code !== null) console.warn("control.renew", e);  // the status shows who holds it now
    } finally {
      S.renewInflight = false;
    }
  }

  async function refreshFaults() {
    try {
      const r = await call("fault.list");
      renderFaults(r.faults);
    } catch (e) {
      console.warn("fault.list", e);
    }
    pollStatus();
  }

  async function refreshProfiles() {
    if (S.profileListInflight) return;
    S.profileListInflight = true;
    try {
      const r = await call("profile.list");
      S.profiles = {};
      for (const p of r.profiles || []) S.profiles[p.profile_id] = p;
    } catch (e) {
      console.warn("profile.list", e);
    } finally {
      S.profileListInflight = false;
    }
  }

  // ---------------------------------------------------------------- rendering
  function setConn(kind, text) {
    const c = $("conn");
    c.className = `conn ${kind}`;
    c.textContent = text;
  }

  function showBanner(kind, text) {
    const b = $("auth-banner");
    if (!kind) {
      b.hidden = true;
      b.textContent = "";
      return;
    }
    b.hidden = false;
    b.className = `banner banner-${kind}`;
    b.textContent = text;
  }

  function applyStatus(st) {
    if (!st || typeof st !== "object") return;
    S.status = st;
    S.statusAt = Date.now();
    document.body.classList.remove("stale");

    const state = $("state");
    state.textContent = st.state || "—";
    state.dataset.state = st.state || "unknown";
    state.title = "";

    const faults = st.faults || [];
    const fc = $("fault-count");
    fc.textContent = faults.length ? `${faults.length} latched` : "none";
    fc.className = `pill ${faults.length ? "bad" : "ok"}`;
    fc.dataset.value = String(faults.length);
    renderFaults(faults);
    document.querySelector(".card-faults").classList.toggle("alarm", faults.length > 0);

    renderField(st);
    renderCurrents(st);
    renderControl();
    renderLoop(st.loop);
    renderProfile(st.profile);
    renderLog(st.log);
    renderDevices(st.devices || []);
    pushHistory(st);
    prefillInputs(st);
  }

  function renderField(st) {
    const target = st.target_nT, rb = st.field_nT, bg = st.background_nT;
    AXES.forEach((a, i) => {
      setNum(`target-${a}`, target ? target[i] : null, 1);
      setNum(`readback-${a}`, rb ? rb[i] : null, 1);
      const d = target && rb && isNum(target[i]) && isNum(rb[i]) ? rb[i] - target[i] : null;
      setNum(`diff-${a}`, d, 2, fmtSigned(d, 2));
      setNum(`background-${a}`, bg ? bg[i] : null, 1);
    });
    setNum("target-mag", magnitude(target), 1);
    setNum("readback-mag", magnitude(rb), 1);
    setNum("background-mag", magnitude(bg), 1);
    const settled = $("settled");
    settled.textContent = st.settled ? "yes" : "no";
    settled.style.color = st.settled ? "var(--ok)" : "var(--warn)";

    const names = (st.devices || []).filter((d) => d.kind === "magnetometer").map((d) => d.name);
    if (names.join("\n") !== S.magNames.join("\n")) {
      S.magNames = names;
      buildMagRows(st.devices || []);
    }
  }

  const magId = (name) => "mag-" + String(name).replace(/[^A-Za-z0-9_-]/g, "_");

  // Calibrated magnetometers under the nT columns; the others in a section of their own, in
  // their engineering units (EU), so that no EU number stands under an nT heading.
  function buildMagRows(devices) {
    const body = $("mag-rows"), euBody = $("mag-eu-rows");
    body.replaceChildren(el("tr", { class: "mag-head" }, el("th", { colspan: "5" }, "Calibrated magnetometers, nT")));
    euBody.replaceChildren(el("tr", { class: "mag-head" },
      el("th", { colspan: "5" }, "Uncalibrated, in EU (not nT)")));
    euBody.hidden = true;
    if (!S.magNames.length) {
      body.append(el("tr", {}, el("td", { colspan: "5", class: "na" }, "no magnetometers configured")));
      return;
    }
    for (const name of S.magNames) {
      const id = magId(name);
      const dev = devices.find((d) => d.name === name) || {};
      const row = el("tr", { class: "mag-row", id: `${id}-row` },
        el("th", { title: dev.identity || "" }, name, el("span", { class: "sub", id: `${id}-sub` }, "…")),
        ...AXES.map((a) => el("td", { id: `${id}-${a}` }, "—")),
        el("td", { id: `${id}-mag` }, "—"));
      placeMagRow(row, S.magUnits[name] || "nT");
    }
  }

  function placeMagRow(row, unit) {
    const into = unit === "EU" ? $("mag-eu-rows") : $("mag-rows");
    if (row.parentNode !== into) into.append(row);
    $("mag-eu-rows").hidden = $("mag-eu-rows").rows.length < 2;
    $("mag-rows").hidden = $("mag-rows").rows.length < 2 && !$("mag-eu-rows").hidden;
  }

  function renderMagnetometer(name) {
    const id = magId(name);
    const entry = S.mags[name];
    if (!entry || !$(`${id}-row`)) return;
    const sub = $(`${id}-sub`);
    if (entry.error) {
      AXES.forEach((a) => setNum(`${id}-${a}`, null, 1));
      setNum(`${id}-mag`, null, 1);
      sub.textContent = `no reading: ${entry.error.message}`;
      sub.style.color = "var(--bad)";
      return;
    }
    const r = entry.result;
    const calibrated = Array.isArray(r.field_nT);
    const v = calibrated ? r.field_nT : r.eu_mean;
    S.magUnits[name] = calibrated ? "nT" : "EU";
    placeMagRow($(`${id}-row`), S.magUnits[name]);
    AXES.forEach((a, i) => setNum(`${id}-${a}`, v ? v[i] : null, 1));
    setNum(`${id}-mag`, magnitude(v), 1);
    const parts = [r.role && r.role !== name ? r.role : ""];
    parts.push(calibrated ? "calibrated" : "uncalibrated, EU");
    if (isNum(r.temperature_C)) parts.push(`${fmt(r.temperature_C, 1)} °C`);
    if (r.invalid || r.overload) parts.push(`${r.invalid} invalid, ${r.overload} overload`);
    sub.textContent = parts.filter(Boolean).join(" · ");
    sub.style.color = "";
  }

  function currentLimits() {
    const l = S.describe && S.describe.limits && S.describe.limits.current_A;
    return Array.isArray(l) ? l : null;
  }

  function renderCurrents(st) {
    const limits = currentLimits();
    const cmd = st.commanded_A || [], rb = st.readback_A || [], meas = st.measured_A || [];
    AXES.forEach((a, i) => {
      setNum(`current-${a}`, cmd[i], 5);
      setNum(`current-${a}-readback`, rb[i], 5, isNum(rb[i]) ? `${fmt(rb[i], 5)} A` : "—");
      setNum(`current-${a}-measured`, meas[i], 5, isNum(meas[i]) ? `${fmt(meas[i], 5)} A` : "—");
      const lim = limits && isNum(limits[i]) && limits[i] > 0 ? limits[i] : null;
      $(`limit-lo-${a}`).textContent = lim ? `${fmt(-lim, lim < 10 ? 1 : 0)} A` : "— A";
      $(`limit-hi-${a}`).textContent = lim ? `+${fmt(lim, lim < 10 ? 1 : 0)} A` : "— A";
      const shown = isNum(meas[i]) ? meas[i] : isNum(rb[i]) ? rb[i] : null;
      const fill = $(`bar-fill-${a}`), marker = $(`bar-cmd-${a}`), bar = $(`bar-${a}`);
      if (lim && isNum(shown)) {
        const f = Math.max(-1, Math.min(1, shown / lim));
        fill.style.left = `${50 + Math.min(0, f) * 50}%`;
        fill.style.width = `${Math.abs(f) * 50}%`;
      } else {
        fill.style.width = "0";
      }
      if (lim && isNum(cmd[i])) {
        const f = Math.max(-1, Math.min(1, cmd[i] / lim));
        marker.style.left = `${50 + f * 50}%`;
        marker.style.display = "block";
        const pct = Math.abs(cmd[i]) / lim * 100;
        $(`current-${a}-pct`).textContent = `${fmt(pct, 1)} % of limit`;
        bar.classList.toggle("over", Math.abs(cmd[i]) > 0.9 * lim || (isNum(shown) && Math.abs(shown) > 0.9 * lim));
      } else {
        marker.style.display = "none";
        $(`current-${a}-pct`).textContent = "— % of limit";
      }
      const axis = (st.axes || []).find((x) => x.axis === a) || (st.axes || [])[i];
      const flags = $(`axis-${a}-flags`);
      flags.replaceChildren();
      if (axis) {
        flags.append(axis.output_on === true ? el("span", { class: "flag ok" }, "output on")
          : axis.output_on === false ? el("span", { class: "flag off" }, "output off")
          : el("span", { class: "flag off" }, "output unknown"));
        flags.append(axis.faulted ? el("span", { class: "flag bad" }, "faulted") : el("span", { class: "flag ok" }, "no fault"));
      }
    });
  }

  function holdsControl(ctl) {
    if (!ctl) return false;
    if (S.session !== null && ctl.session === S.session) return true;
    return S.owner !== null && ctl.owner === S.owner;
  }

  function leaseText(ctl) {
    if (!ctl) return "";
    if (ctl.expires === null || ctl.expires === undefined) return "while its connection is open";
    const left = (Date.parse(ctl.expires) - Date.now()) / 1000;
    return `lease ${fmt(ctl.lease_s, 0)} s, until ${utcTime(ctl.expires)}${Number.isFinite(left) ? ` (${fmt(Math.max(0, left), 0)} s left)` : ""}`;
  }

  function renderControl() {
    const ctl = S.status ? S.status.control : undefined;
    const mine = S.ready && holdsControl(ctl);
    const holder = $("holder");
    const note = $("lock-note");
    document.body.classList.toggle("not-mine", !mine);
    holder.dataset.owner = ctl ? ctl.owner : "";
    holder.dataset.mine = mine ? "true" : "false";
    if (ctl === undefined || !S.ready) {
      holder.className = "holder none";
      holder.textContent = "—";
      note.className = "lock-note lock-none";
      note.textContent = S.ready ? "waiting for status…" : "not connected to coild";
      return;
    }
    if (!ctl) {
      holder.className = "holder none";
      holder.textContent = "nobody";
      holder.title = "";
      note.className = "lock-note lock-none";
      note.replaceChildren("Nobody holds control.",
        el("span", { class: "sub" }, "Take control before writing; a write while nobody holds it takes it implicitly for this page."));
      return;
    }
    const who = `${ctl.owner} (session ${ctl.session}, ${ctl.peer})`;
    holder.title = `${who}; ${leaseText(ctl)}`;
    if (mine) {
      holder.className = "holder mine";
      holder.textContent = `${ctl.owner} — this page · ${leaseText(ctl)}`;
      note.className = "lock-note lock-mine";
      note.replaceChildren(`This page holds control as ${ctl.owner}.`,
        el("span", { class: "sub" }, `Session ${ctl.session}, ${ctl.peer}; ${leaseText(ctl)}. The page's requests renew the lease while it is open.`));
    } else {
      holder.className = "holder other";
      holder.textContent = `${ctl.owner} · session ${ctl.session} · ${ctl.peer} · ${leaseText(ctl)}`;
      note.className = "lock-note lock-other";
      note.replaceChildren(`Control is held by ${who}.`,
        el("span", { class: "sub" }, `Writes from this page will be refused by coild; ${leaseText(ctl)}.`));
    }
  }

  function renderFaults(faults) {
    const box = $("faults");
    box.replaceChildren();
    if (!faults || !faults.length) {
      box.append(el("div", { class: "no-faults" }, "No faults latched."));
      return;
    }
    for (const f of faults) {
      box.append(el("div", { class: "fault" },
        el("div", { class: "f-head" }, `#${f.id} ${f.device} — ${f.reason} (${f.code})`),
        el("div", { class: "f-msg" }, f.message),
        el("div", { class: "f-time" }, f.time)));
    }
  }

  function statePill(id, text, kind) {
    const p = $(id);
    p.textContent = text;
    p.className = `pill ${kind || ""}`;
  }

  function renderLoop(loop) {
    const box = $("loop-text");
    if (!loop) {
      statePill("loop-state", "not configured");
      box.textContent = "no control.loop in the facility config";
      return;
    }
    const kind = loop.state === "running" ? "ok" : loop.state === "suspended" ? "warn" : "";
    statePill("loop-state", `${loop.mode} · ${loop.state}`, kind);
    const rows = [];
    if (loop.reason) rows.push([kv("suspended:", loop.reason)]);
    rows.push([kv("error", fmtVec(loop.error_nT, 1, "nT"))]);
    rows.push([kv("correction", fmtVec(loop.correction_nT, 1, "nT"))]);
    if (loop.limit) rows.push([kv("clamped by", loop.limit)]);
    const lat = loop.latency;
    rows.push([kv("settled", loop.settled ? "yes" : "no"), kv("samples", fmt(loop.samples, 0))]);
    rows.push([kv("latency p50", lat ? fmtDuration(lat.p50_s) : "—"), kv("p99", lat ? fmtDuration(lat.p99_s) : "—")]);
    lines(box, rows);
  }

  function renderProfile(p) {
    const box = $("profile-text");
    const bar = $("profile-bar");
    if (!p || p.profile_id === null || p.profile_id === undefined) {
      statePill("profile-state", "idle");
      box.textContent = "none played yet";
      bar.style.width = "0";
      return;
    }
    const info = S.profiles[p.profile_id];
    if (!info) refreshProfiles();
    const kind = p.state === "playing" ? "info" : p.state === "paused" ? "warn" : p.state === "done" ? "ok" : "";
    statePill("profile-state", p.lead_in ? `${p.state} · lead-in` : p.state, kind);
    const dur = info ? info.duration_s : null;
    let frac = 0;
    if (isNum(dur) && dur > 0) frac = Math.max(0, Math.min(1, p.t_s / dur));
    if (p.state === "done") frac = 1;
    bar.style.width = `${frac * 100}%`;
    const rows = [[kv("profile", `#${p.profile_id}${info ? ` “${info.name}”` : ""}`)],
      [kv("point", `${fmt(p.index, 0)}${info ? ` / ${fmt(info.points - 1, 0)}` : ""}`)],
      [kv("t", `${fmt(p.t_s, 1)}${isNum(dur) ? ` / ${fmt(dur, 1)}` : ""} s`)],
      [kv("speed", `${fmt(p.speed, 1)}×`), kv("lag", fmtDuration(p.lag_s)), kv("loops", fmt(p.loops_done, 0))]];
    if (p.error) rows.push([el("span", { class: "v bad-text" }, p.error)]);
    lines(box, rows);
  }

  function renderSweep() {
    const box = $("sweep-text");
    const bar = $("sweep-bar");
    const sw = S.sweep;
    if (!sw) {
      statePill("sweep-state", "none");
      box.textContent = sw === null ? "none started yet" : "—";
      bar.style.width = "0";
      return;
    }
    const kind = sw.state === "running" ? "info" : sw.state === "paused" ? "warn" : sw.state === "done" ? "ok"
      : sw.state === "failed" ? "bad" : "";
    statePill("sweep-state", sw.state, kind);
    const frac = sw.total ? Math.max(0, Math.min(1, sw.point / sw.total)) : 0;
    bar.style.width = `${(sw.state === "done" ? 1 : frac) * 100}%`;
    const rows = [[kv("sweep", `#${sw.sweep_id}`), kv("point", `${fmt(sw.point, 0)} / ${fmt(sw.total, 0)}`)],
      [kv("ETA", isNum(sw.eta_s) ? fmtEta(sw.eta_s) : "—")]];
    if (sw.error) rows.push([el("span", { class: "v bad-text" }, sw.error)]);
    lines(box, rows);
  }

  function fmtEta(s) {
    if (s < 120) return `${fmt(s, 1)} s`;
    if (s < 7200) return `${fmt(s / 60, 1)} min`;
    return `${fmt(s / 3600, 1)} h`;
  }

  function renderLog(log) {
    const box = $("log-text");
    if (!log) {
      statePill("log-state", "—");
      box.textContent = "—";
      return;
    }
    statePill("log-state", log.active ? "recording" : "closed", log.active ? "info" : "");
    lines(box, [[kv("file", log.file || "—")], [kv("rows", fmt(log.rows, 0)), kv("dropped", fmt(log.dropped, 0))]]);
  }

  function renderDevices(devices) {
    const body = $("devices");
    body.replaceChildren();
    if (!devices.length) {
      body.append(el("tr", {}, el("td", { colspan: "15", class: "muted" }, "no devices")));
      return;
    }
    const count = (v, bad) => {
      const td = el("td", { class: "n" }, isNum(v) ? fmt(v, 0) : "—");
      if (bad && isNum(v) && v > 0) td.classList.add("nonzero");
      return td;
    };
    for (const d of devices) {
      const s = d.stats || {};
      const mag = d.kind === "magnetometer";
      body.append(el("tr", { id: `device-${String(d.name).replace(/[^A-Za-z0-9_-]/g, "_")}` },
        el("td", { title: d.identity || "" }, el("b", {}, d.name)),
        el("td", {}, mag ? "magnetometer" : d.kind === "current_source" ? "current source" : d.kind),
        el("td", { class: d.connected ? "link-ok" : "link-bad" }, d.connected ? "connected" : "DISCONNECTED"),
        count(s.ok, false), count(s.errors, true), count(s.transient_errors, false), count(s.reconnects, true),
        el("td", { class: "n" }, fmtDuration(s.last_io_s)), el("td", { class: "n" }, fmtDuration(s.max_io_s)),
        mag ? count(d.samples, false) : el("td", { class: "n muted" }, ""),
        mag ? count(d.invalid, true) : el("td", { class: "n muted" }, ""),
        mag ? count(d.overload, true) : el("td", { class: "n muted" }, ""),
        mag ? count(d.lost, true) : el("td", { class: "n muted" }, ""),
        mag ? count(d.missed_deadlines, true) : el("td", { class: "n muted" }, ""),
        el("td", { class: "err" }, s.last_error || "")));
    }
  }

  function renderTimes() {
    if (S.statusAt) {
      const age = (Date.now() - S.statusAt) / 1000;
      $("updated").textContent = `status ${clock(new Date(S.statusAt))} UTC (${fmt(age, 1)} s ago)`;
      const stale = age * 1000 > STALE_MS;
      document.body.classList.toggle("stale", stale);
      if (S.ready) setConn(stale ? "wait" : "ok", stale ? `connected; no status for ${fmt(age, 0)} s` : "connected");
    }
    renderControl();  // the lease countdown
  }

  function prefillInputs(st) {
    if (S.prefilled || !Array.isArray(st.target_nT)) return;
    S.prefilled = true;
    if (AXES.every((a) => $(`field-${a}`).value === "")) copyTarget();
  }

  function copyTarget() {
    const t = S.status && S.status.target_nT;
    if (!Array.isArray(t)) return;
    AXES.forEach((a, i) => { if (isNum(t[i])) $(`field-${a}`).value = String(Math.round(t[i] * 10) / 10); });
  }

  // ---------------------------------------------------------------- plots
  function pushHistory(st) {
    const now = Date.now() / 1000;
    const last = S.history[S.history.length - 1];
    if (last && now - last.t < 0.2) return;
    const current = AXES.map((_, i) => {
      const m = st.measured_A && st.measured_A[i];
      const r = st.readback_A && st.readback_A[i];
      return isNum(m) ? m : isNum(r) ? r : null;
    });
    // The latest reading of each calibrated magnetometer, if it is fresh (polled at 2 Hz).
    const m = {};
    for (const [name, entry] of Object.entries(S.mags)) {
      const b = entry.result && entry.result.field_nT;
      if (Array.isArray(b) && Date.now() - entry.at < STALE_MS) m[name] = b;
    }
    S.history.push({ t: now, f: st.field_nT || null, tg: st.target_nT || null, i: current, m });
    while (S.history.length && now - S.history[0].t > HISTORY_S + 5) S.history.shift();
  }

  // coild keeps the last 10 minutes at 10 Hz (GET /history): on connect, and so on every
  // reload, the plots start from those, not empty. Its times are shifted so that its last
  // sample is now: the browser's clock need not agree with coild's.
  async function loadHistory() {
    const token = $("token").value;
    let h;
    try {
      const r = await fetch("/history", { headers: token ? { Authorization: `Bearer ${token}` } : {} });
      if (!r.ok) throw new Error(`HTTP ${r.status}`);
      h = await r.json();
    } catch (e) {
      console.warn("/history", e);
      return;
    }
    for (const m of h.magnetometers || []) S.magUnits[m.name] = m.unit;
    if (!Array.isArray(h.t) || !h.t.length) return;
    const shift = Date.now() / 1000 - h.t[h.t.length - 1];
    const calibrated = (h.magnetometers || []).filter((m) => m.unit === "nT");
    const loaded = h.t.map((t, k) => ({
      t: t + shift, f: h.field_nT[k], tg: h.target_nT[k], i: h.current_A[k],
      m: Object.fromEntries(calibrated.map((m) => [m.name, m.values[k]])),
    }));
    ensureResidualCharts();
    const since = loaded[loaded.length - 1].t;
    S.history = loaded.concat(S.history.filter((e) => e.t > since));
    updateCharts();
  }

  function makeChart(canvas, unit, withTarget) {
    const datasets = [];
    AXES.forEach((a) => datasets.push({
      label: a.toUpperCase(), data: [], borderColor: COLORS[a], backgroundColor: COLORS[a],
      borderWidth: 1.6, pointRadius: 0, tension: 0, spanGaps: false,
    }));
    if (withTarget) {
      AXES.forEach((a) => datasets.push({
        label: `${a.toUpperCase()} target`, data: [], borderColor: COLORS[a], backgroundColor: COLORS[a],
        borderWidth: 1, borderDash: [5, 4], pointRadius: 0, tension: 0, stepped: true,
      }));
    }
    const tickFont = { size: 11 };
    return new window.Chart(canvas.getContext("2d"), {
      type: "line",
      data: { datasets },
      options: {
        animation: false,
        responsive: true,
        maintainAspectRatio: false,
        parsing: false,
        normalized: true,
        interaction: { mode: "nearest", axis: "x", intersect: false },
        scales: {
          x: {
            type: "linear", min: -HISTORY_S, max: 0,
            title: { display: true, text: "seconds ago", font: tickFont },
            ticks: { font: tickFont, maxTicksLimit: 11, callback: (v) => (v === 0 ? "now" : String(-v)) },
            grid: { color: "#e8ecf0" },
          },
          y: {
            title: { display: true, text: unit, font: tickFont },
            ticks: {
              font: tickFont,
              callback: function (v, i, ticks) {
                const t = window.Chart.Ticks.formatters.numeric.call(this, v, i, ticks);
                return String(t).replace(/,/g, "\u2009").replace(/^-/, "\u2212");
              },
            },
            suggestedMin: unit === "A" ? -0.1 : undefined,
            suggestedMax: unit === "A" ? 0.1 : undefined,
            grid: { color: "#e8ecf0" },
          },
        },
        plugins: {
          legend: {
            position: "top", align: "end",
            labels: { boxWidth: 14, boxHeight: 2, font: tickFont, filter: (item) => !item.text.endsWith("target") },
          },
          tooltip: {
            callbacks: {
              title: (items) => (items.length ? `${fmt(-items[0].parsed.x, 1)} s ago` : ""),
              label: (item) => `${item.dataset.label}: ${fmt(item.parsed.y, unit === "A" ? 5 : 1)} ${unit}`,
            },
          },
        },
      },
    });
  }

  function initCharts() {
    if (!window.Chart) {
      for (const id of ["plot-field", "plot-current"]) {
        $(id).replaceWith(el("div", { class: "muted" }, "Chart.js did not load (/vendor/chart.min.js); the plots are off."));
      }
      return;
    }
    window.Chart.defaults.font.family = getComputedStyle(document.body).fontFamily;
    window.Chart.defaults.color = "#5f6b7a";
    S.charts = {
      field: makeChart($("plot-field"), "nT", true),
      current: makeChart($("plot-current"), "A", false),
      residual: {},            // magnetometer name -> its target − measured chart
    };
  }

  // One plot of target − measured (x, y, z) per calibrated magnetometer, made once its unit is
  // known (from /history or its first reading).
  function ensureResidualCharts() {
    if (!S.charts) return;
    const box = $("residual-plots");
    for (const [name, unit] of Object.entries(S.magUnits)) {
      if (unit !== "nT" || S.charts.residual[name]) continue;
      if (!Object.keys(S.charts.residual).length) box.replaceChildren();
      const canvas = el("canvas", { id: `plot-res-${magId(name)}` });
      box.append(el("div", {}, el("div", { class: "caption" }, name), el("div", { class: "plot" }, canvas)));
      S.charts.residual[name] = makeChart(canvas, "nT", false);
    }
  }

  function updateCharts() {
    if (!S.charts) return;
    ensureResidualCharts();
    const now = Date.now() / 1000;
    const series = (key, i) => S.history.map((h) => ({ x: h.t - now, y: h[key] && isNum(h[key][i]) ? h[key][i] : null }));
    const fd = S.charts.field.data.datasets, cd = S.charts.current.data.datasets;
    AXES.forEach((_, i) => {
      fd[i].data = series("f", i);
      fd[i + 3].data = series("tg", i);
      cd[i].data = series("i", i);
    });
    const span = S.history.length ? now - S.history[0].t : 0;
    // For a reader (and the browser test): how far back the plots' data reach, s.
    $("plot-field").dataset.historyS = span.toFixed(1);
    $("plot-field").dataset.points = String(S.history.length);
    for (const [name, chart] of Object.entries(S.charts.residual)) {
      AXES.forEach((_, i) => {
        chart.data.datasets[i].data = S.history.map((h) => {
          const b = h.m && h.m[name];
          const ok = h.tg && b && isNum(h.tg[i]) && isNum(b[i]);
          return { x: h.t - now, y: ok ? h.tg[i] - b[i] : null };
        });
      });
    }
    const min = -S.windowS;
    const charts = [S.charts.field, S.charts.current, ...Object.values(S.charts.residual)];
    for (const c of charts) {
      c.options.scales.x.min = min;
      c.options.scales.x.ticks.stepSize = -min / 6;
      c.update("none");
    }
  }

  // ---------------------------------------------------------------- writes
  function showRefusal(label, e) {
    const box = $("error");
    let text = `${label} refused: ${e.message}`;
    const reason = e.data && e.data.reason;
    if (e.code !== null && e.code !== undefined) text += ` [${e.code}${reason ? ` ${reason}` : ""}]`;
    const h = e.data && e.data.holder;
    if (h && !e.message.includes(h.owner)) text += `; control is held by ${h.owner} (session ${h.session}, ${h.peer})`;
    if (e.data && e.data.path) text += ` at ${e.data.path}`;
    box.textContent = `${clock(new Date())} ${text}`;
    box.dataset.code = e.code === null || e.code === undefined ? "" : String(e.code);
    box.dataset.reason = reason || "";
    box.dataset.holder = h ? h.owner : "";
    logEvent("refused", box.textContent);
  }

  function showResult(text) {
    $("result").textContent = `${clock(new Date())} ${text}`;
    logEvent("result", $("result").textContent);
  }

  // The last refusals and results, newest first: a success no longer hides the refusal before.
  function logEvent(kind, text) {
    const list = $("events");
    list.prepend(el("li", { class: `event-${kind}`, "data-kind": kind }, text));
    while (list.children.length > EVENTS_KEPT) list.lastChild.remove();
  }

  async function write(button, label, method, params, describe) {
    button.disabled = true;
    try {
      const r = await call(method, params, WRITE_TIMEOUT_MS);
      showResult(describe(r));
      return r;
    } catch (e) {
      showRefusal(label, e);
      return undefined;
    } finally {
      button.disabled = false;
      pollStatus();
    }
  }

  const describeSet = (what) => (r) =>
    `${what} accepted: target ${fmtVec(r.target_nT, 1, "nT")}, currents ${fmtVec(r.currents_A, 5, "A")}, ramp ${fmt(r.ramp_s, 2)} s`;

  function readFieldInputs() {
    const B = [];
    for (const a of AXES) {
      const raw = $(`field-${a}`).value.trim();
      const v = raw === "" ? NaN : Number(raw);
      if (!Number.isFinite(v)) {
        showRefusal("set field", { code: null, data: {}, message: `B_${a} is not a number: enter the field in nT` });
        $(`field-${a}`).focus();
        return null;
      }
      B.push(v);
    }
    return B;
  }

  function onSetField() {
    const B = readFieldInputs();
    if (!B) return;
    write($("set-field"), "field.set", "field.set", { B_nT: B }, describeSet("field.set"));
  }

  function onZero() {
    write($("zero"), "field.zero", "field.zero", {}, describeSet("field.zero"));
  }

  function onFaultClear() {
    write($("fault-clear"), "fault.clear", "fault.clear", undefined, (r) => `fault.clear: ${r.cleared} fault${r.cleared === 1 ? "" : "s"} cleared`)
      .then(() => refreshFaults());
  }

  async function onTakeControl() {
    const owner = $("owner").value.trim();
    const params = {};
    if (owner) params.owner = owner;
    const lease = $("lease").value.trim();
    if (lease !== "") {
      const v = Number(lease);
      if (!Number.isFinite(v)) {
        showRefusal("control.acquire", { code: null, data: {}, message: "the lease is not a number of seconds" });
        return;
      }
      params.lease_s = v;
    }
    if ($("force").checked) params.force = true;
    try { localStorage.setItem("coild.owner", owner); } catch (e) { /* storage off */ }
    const r = await write($("take-control"), "control.acquire", "control.acquire", params, (res) => {
      const h = res.holder || {};
      return `control taken as ${h.owner}; ${leaseText(h)}`;
    });
    if (r) {
      S.owner = r.holder ? r.holder.owner : owner || null;
      S.rejoinOwner = owner || null;
      $("force").checked = false;
      if (S.status) S.status.control = r.holder;
      renderControl();
    }
  }

  async function onReleaseControl() {
    const r = await write($("release-control"), "control.release", "control.release", undefined, () => "control released");
    if (r) {
      S.rejoinOwner = null;
      if (S.status) S.status.control = null;
      renderControl();
    }
  }

  // ---------------------------------------------------------------- wiring
  function init() {
    try { $("owner").value = localStorage.getItem("coild.owner") || ""; } catch (e) { /* storage off */ }
    $("set-field").addEventListener("click", onSetField);
    $("zero").addEventListener("click", onZero);
    $("fault-clear").addEventListener("click", onFaultClear);
    $("take-control").addEventListener("click", onTakeControl);
    $("release-control").addEventListener("click", onReleaseControl);
    $("copy-target").addEventListener("click", copyTarget);
    $("plot-window").addEventListener("change", (ev) => {
      S.windowS = Number(ev.target.value);
      updateCharts();
    });
    for (const a of AXES) {
      $(`field-${a}`).addEventListener("keydown", (ev) => { if (ev.key === "Enter") onSetField(); });
    }
    $("auth-form").addEventListener("submit", (ev) => { ev.preventDefault(); authenticate(); });
    setInterval(showReconnect, 1000);
    initCharts();
    renderControl();
    connect();
  }

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init);
  else init();
})();
