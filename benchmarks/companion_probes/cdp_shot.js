// Screenshot through the DevTools protocol (chromium --headless=new --remote-debugging-port=9333 running):
// usage: node cdp_shot.js URL OUT.png WAIT_MS  (chromium already listening on 9333)
const [url, out, waitMs] = process.argv.slice(2);
(async () => {
  const targets = await (await fetch("http://127.0.0.1:9333/json")).json();
  const page = targets.find(t => t.type === "page");
  const ws = new WebSocket(page.webSocketDebuggerUrl);
  let id = 0; const pending = {};
  const send = (method, params = {}) => new Promise(r => { const i = ++id; pending[i] = r; ws.send(JSON.stringify({id: i, method, params})); });
  ws.onmessage = m => { const d = JSON.parse(m.data); if (d.id && pending[d.id]) pending[d.id](d); };
  await new Promise(r => ws.onopen = r);
  await send("Page.enable");
  await send("Emulation.setDeviceMetricsOverride", {width: 1600, height: 1000, deviceScaleFactor: 1, mobile: false});
  await send("Page.navigate", {url});
  await new Promise(r => setTimeout(r, Number(waitMs)));
  const shot = await send("Page.captureScreenshot", {format: "png"});
  require("fs").writeFileSync(out, Buffer.from(shot.result.data, "base64"));
  console.log("wrote", out);
  process.exit(0);
})();
