
document.addEventListener('load',function(e){var t=e.target;if(t.tagName==='IMG')t.classList.add('loaded')},true);
document.addEventListener('error',function(e){var t=e.target;if(t.tagName==='IMG'){t.classList.add('missing');
t.title='missing file: '+t.getAttribute('src')}},true);
document.addEventListener('click',function(e){var t=e.target,lb=document.getElementById('lightbox');if(!lb)return;
if(t.tagName==='IMG'&&t.closest('figure')){lb.querySelector('img').src=t.currentSrc||t.src;
lb.querySelector('div').textContent=t.alt;lb.classList.add('open');e.preventDefault()}
else if(t.closest('#lightbox')){lb.classList.remove('open')}});
document.addEventListener('keydown',function(e){if(e.key==='Escape'){var lb=document.getElementById('lightbox');
if(lb)lb.classList.remove('open')}});
// Calls filter: every .filters form holds the same choice; a call (table row, card) shows when its
// outcome group is ticked, it was gated (if asked) and it moved the chosen arm.
document.addEventListener('change',function(e){var f=e.target.closest('form.filters');if(!f)return;
var on={},gated=f.querySelector('[name=gated]'),arm=f.querySelector('[name=arm]');
f.querySelectorAll('[name=group]').forEach(function(i){on[i.value]=i.checked});
document.querySelectorAll('form.filters').forEach(function(g){g.querySelectorAll('[name=group]').forEach(function(i){
i.checked=on[i.value]});var x=g.querySelector('[name=gated]');if(x&&gated)x.checked=gated.checked;
var a=g.querySelector('[name=arm]');if(a&&arm)a.value=arm.value});
var shown=0,all=0;document.querySelectorAll('section.call[data-group],#calls tr[data-group]').forEach(function(c){
var ok=on[c.dataset.group]&&(!gated||!gated.checked||c.dataset.gated==='1')&&
(!arm||!arm.value||(' '+c.dataset.arms+' ').indexOf(' '+arm.value+' ')>=0);c.hidden=!ok;
if(c.tagName==='SECTION'){all++;if(ok)shown++}});
document.querySelectorAll('form.filters .count').forEach(function(s){s.textContent=shown+' of '+all+' shown'})});
// Video synced to the calls: a call's seek button shows the frame of the observation it answered
// (one frame per decision point); while the video plays, the calls at its frame are marked.
function roboiclFrame(v){var n=+v.dataset.frames;return n&&v.duration?Math.min(n-1,Math.floor(v.currentTime*n/v.duration)):-1}
document.addEventListener('click',function(e){var b=e.target.closest('button.seek'),v=document.getElementById('video');
if(!b||!v)return;var go=function(){v.pause();v.currentTime=(+b.dataset.frame+0.5)*v.duration/+v.dataset.frames};
if(v.readyState>=1)go();else v.addEventListener('loadedmetadata',go,{once:true});
if(b.closest('section.call'))v.scrollIntoView({block:'center'})});
document.addEventListener('timeupdate',function(e){var v=e.target;if(v.id!=='video')return;var k=String(roboiclFrame(v));
document.querySelectorAll('[data-frame][data-call]').forEach(function(c){c.classList.toggle('now-playing',c.dataset.frame===k)})},true);
// Compare page: play a pair's two videos together from their start (one frame per decision point each).
document.addEventListener('click',function(e){var b=e.target.closest('button.playboth');if(!b)return;
b.closest('section').querySelectorAll('video').forEach(function(v){v.currentTime=0;v.play()})});
